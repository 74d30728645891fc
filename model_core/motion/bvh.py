"""BVH files: reading, writing (exact round trip), forward kinematics and the inverse.

Conventions (the common BVH reading, also Blender's importer):
- Rotation channels are Euler angles in degrees, applied intrinsically in the listed order:
  for `Zrotation Yrotation Xrotation` the local rotation is R = Rz @ Ry @ Rx.
- A joint's local translation is its OFFSET; position channels, where a joint has them,
  replace the offset on their axis (root motion, or exporters that key every joint).
- End sites become joints named `<Parent>End` (e.g. `HeadEnd`, `LThumbEnd`) with no channels.
- World position of joint j: p_j = p_parent + G_parent @ t_j, with G_j = G_parent @ R_j.

The files' units are kept; `scale` (metres per file unit) converts positions to metres.
The CMU conversion's unit is 1/0.45 inch = 0.0564 m (`CMU_UNIT_M`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..limits import DEFAULT_LIMITS
from ..rotations import best_rotation, euler_to_matrix, matrix_between, matrix_to_euler
from ..safe_io import write_text_atomic
from ..skeleton import CMU_UNIT_M, Skeleton  # noqa: F401  (CMU_UNIT_M re-exported)

_CHANNELS = {f"{a}{kind}".lower(): f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}
_AXIS = {"X": 0, "Y": 1, "Z": 2}


MAX_DEPTH = 256   # joints nested deeper than this are no body (a hand's finger tip is ~30 deep)


class BvhError(ValueError):
    """A BVH file cannot be read or written; the message names the file and the problem."""


@dataclass(frozen=True)
class BvhSkeleton:
    """The HIERARCHY part: joints parents-first, with offsets (file units) and channels."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray                  # (J, 3) file units
    channels: tuple[tuple[str, ...], ...]  # per joint, e.g. ("Zrotation", "Yrotation", "Xrotation")
    end_sites: tuple[bool, ...]          # True for joints that were `End Site` blocks

    def index(self, name: str) -> int:
        """Index of a joint by name, with an error listing the joints."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"BVH skeleton has no joint {name!r}; joints are {list(self.names)}") from None

    @property
    def num_joints(self) -> int:
        """Joints including end sites."""
        return len(self.names)

    @property
    def num_channels(self) -> int:
        """Motion values per frame."""
        return sum(len(c) for c in self.channels)

    def channel_slices(self) -> list[slice]:
        """Per joint, its columns in the motion array."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out

    def children(self, j: int) -> list[int]:
        """Direct children of joint j."""
        return [c for c, p in enumerate(self.parents) if p == j]


@dataclass(frozen=True)
class BvhMotion:
    """A BVH file: skeleton, frame time (s) and channel values (F, C) in file units/degrees."""

    skeleton: BvhSkeleton
    frame_time: float
    motion: np.ndarray  # (F, C) float64

    @property
    def fps(self) -> float:
        """Frames per second."""
        return 1.0 / self.frame_time

    @property
    def num_frames(self) -> int:
        """Number of frames."""
        return int(self.motion.shape[0])


# ---- reading -------------------------------------------------------------------------------
def read_bvh(path: str | Path) -> BvhMotion:
    """Read a BVH file."""
    path = Path(path)
    if not path.is_file():
        raise BvhError(f"BVH file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")   # -sig: a UTF-8 BOM is no token
    except OSError as exc:
        raise BvhError(f"cannot read BVH file {path}: {exc}") from None
    return parse_bvh(text, source=str(path))


def parse_bvh(text: str, source: str = "<string>") -> BvhMotion:
    """Parse BVH text (HIERARCHY + MOTION); joints nested deeper than MAX_DEPTH are refused."""
    text = text.removeprefix("\ufeff")
    head, sep, tail = text.partition("MOTION")
    if not sep:
        raise BvhError(f"{source}: no MOTION section; is this a BVH file?")
    tokens = head.replace("{", " { ").replace("}", " } ").split()
    if not tokens or tokens[0].upper() != "HIERARCHY":
        raise BvhError(f"{source}: must start with HIERARCHY")
    names, parents, offsets, channels, ends = [], [], [], [], []
    stack: list[int] = []
    i = 1

    def need(k: int) -> list[str]:
        if i + k > len(tokens):
            raise BvhError(f"{source}: hierarchy ends early (after {tokens[-1]!r})")
        return tokens[i:i + k]

    while i < len(tokens):
        tok = tokens[i]
        upper = tok.upper()
        if upper in ("ROOT", "JOINT") or (upper == "END" and i + 1 < len(tokens)
                                           and tokens[i + 1].upper() == "SITE"):
            if upper == "ROOT" and names:
                raise BvhError(f"{source}: more than one ROOT; only single-skeleton files are supported")
            if upper != "ROOT" and not stack:
                raise BvhError(f"{source}: {tok} outside of the ROOT block")
            is_end = upper == "END"
            if is_end:
                base = f"{names[stack[-1]]}End"
                name, k = base, 2
                while name in names:
                    name, k = f"{base}{k}", k + 1
            else:
                name = need(2)[1]
                if name in names:
                    raise BvhError(f"{source}: joint name {name!r} appears twice")
            i += 2
            if len(stack) >= MAX_DEPTH:
                raise BvhError(f"{source}: joint {name!r} is nested {len(stack) + 1} deep, deeper than the "
                               f"{MAX_DEPTH} any body needs; the hierarchy is damaged")
            if need(1)[0] != "{":
                raise BvhError(f"{source}: expected '{{' after {tok} {name}")
            i += 1
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append(())
            ends.append(is_end)
            stack.append(len(names) - 1)
        elif upper == "OFFSET":
            if not stack:
                raise BvhError(f"{source}: OFFSET outside a joint")
            try:
                offsets[stack[-1]] = [float(v) for v in need(4)[1:]]
            except ValueError:
                raise BvhError(f"{source}: bad OFFSET for {names[stack[-1]]!r}: {need(4)[1:]}") from None
            if not np.isfinite(offsets[stack[-1]]).all():
                raise BvhError(f"{source}: OFFSET of {names[stack[-1]]!r} is not finite: {need(4)[1:]}")
            i += 4
        elif upper == "CHANNELS":
            if not stack:
                raise BvhError(f"{source}: CHANNELS outside a joint")
            try:
                n = int(need(2)[1])
            except ValueError:
                raise BvhError(f"{source}: bad channel count for {names[stack[-1]]!r}") from None
            if not 0 <= n <= 6:
                raise BvhError(f"{source}: joint {names[stack[-1]]!r} declares {n} channels; a BVH joint has "
                               "0 to 6 (X/Y/Z position and rotation)")
            raw = need(2 + n)[2:]
            bad = [c for c in raw if c.lower() not in _CHANNELS]
            if bad:
                raise BvhError(f"{source}: unknown channel {bad[0]!r} on joint "
                               f"{names[stack[-1]]!r}; channels are X/Y/Z + position/rotation")
            chans = tuple(_CHANNELS[c.lower()] for c in raw)
            if len(set(chans)) != len(chans):
                raise BvhError(f"{source}: repeated channel on joint {names[stack[-1]]!r}: {raw}")
            channels[stack[-1]] = chans
            i += 2 + n
        elif tok == "}":
            if not stack:
                raise BvhError(f"{source}: unbalanced '}}' in the hierarchy")
            stack.pop()
            i += 1
        else:
            raise BvhError(f"{source}: unexpected token {tok!r} in the hierarchy")
    if stack:
        raise BvhError(f"{source}: hierarchy has unclosed braces")
    if not names:
        raise BvhError(f"{source}: no ROOT joint")
    missing = [n for n, o in zip(names, offsets) if o is None]
    if missing:
        raise BvhError(f"{source}: joints without OFFSET: {missing}")
    skeleton = BvhSkeleton(tuple(names), tuple(parents), np.array(offsets, dtype=np.float64),
                           tuple(channels), tuple(ends))
    frames, frame_time, motion = _parse_motion(tail, skeleton.num_channels, source)
    return BvhMotion(skeleton, frame_time, motion)


def _parse_motion(tail: str, num_channels: int, source: str) -> tuple[int, float, np.ndarray]:
    lines = tail.strip().splitlines()
    try:
        key, _, value = lines[0].partition(":")
        assert key.strip().lower() == "frames"
        frames = int(value)
        key, _, value = lines[1].partition(":")
        assert key.strip().lower() == "frame time"
        frame_time = float(value)
    except (IndexError, ValueError, AssertionError):
        raise BvhError(f"{source}: MOTION must begin with 'Frames: N' and 'Frame Time: T'") from None
    low, high = 1.0 / DEFAULT_LIMITS.max_fps, 1.0 / DEFAULT_LIMITS.min_fps
    if not (np.isfinite(frame_time) and low <= frame_time <= high):
        raise BvhError(f"{source}: Frame Time {frame_time:g} is not a plausible seconds-per-frame value "
                       f"({low:g} to {high:g} s, e.g. 0.0333333 for 30 fps); fix the MOTION header")
    if frames < 1:
        raise BvhError(f"{source}: the file has no frames (Frames: {frames})")
    try:
        values = np.array(" ".join(lines[2:]).split(), dtype=np.float64)
    except ValueError:
        raise BvhError(f"{source}: MOTION holds a value that is not a number") from None
    if values.size != frames * num_channels:
        raise BvhError(f"{source}: expected {frames} frames x {num_channels} channels = "
                       f"{frames * num_channels} values, found {values.size}")
    values = values.reshape(frames, num_channels)
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        bad = int(np.argmin(finite))
        raise BvhError(f"{source}: MOTION frame {bad} (counting from 0) holds NaN or inf; fix or remove it")
    return frames, frame_time, values


# ---- writing -------------------------------------------------------------------------------
def format_bvh(motion: BvhMotion) -> str:
    """BVH text of a motion; floats are written with repr, so reading it back is exact."""
    sk = motion.skeleton
    if motion.motion.ndim != 2 or motion.motion.shape[1] != sk.num_channels:
        raise BvhError(f"motion has shape {motion.motion.shape}, the skeleton needs "
                       f"(frames, {sk.num_channels})")
    out = ["HIERARCHY"]
    children: dict[int, list[int]] = {}
    for j, p in enumerate(sk.parents):
        children.setdefault(p, []).append(j)
    # depth first with an explicit stack (no recursion: any depth writes); ("close", j) ends a block
    todo: list[tuple[str, int, int]] = [("open", 0, 0)]
    while todo:
        what, j, depth = todo.pop()
        pad = "\t" * depth
        if what == "close":
            out.append(pad + "}")
            continue
        if sk.end_sites[j]:
            out.append(f"{pad}End Site")
        else:
            out.append(f"{pad}{'ROOT' if sk.parents[j] < 0 else 'JOINT'} {sk.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET " + " ".join(repr(float(v)) for v in sk.offsets[j]))
        if not sk.end_sites[j]:
            out.append(f"{pad}\tCHANNELS {len(sk.channels[j])} " + " ".join(sk.channels[j]))
        todo.append(("close", j, depth))
        todo.extend(("open", c, depth + 1) for c in reversed(children.get(j, [])))
    out.append("MOTION")
    out.append(f"Frames: {motion.num_frames}")
    out.append(f"Frame Time: {float(motion.frame_time)!r}")
    out.extend(" ".join(repr(float(v)) for v in row) for row in motion.motion)
    return "\n".join(out) + "\n"


def write_bvh(path: str | Path, motion: BvhMotion) -> None:
    """Write a BVH file atomically (creating parent folders); a failed write leaves the old file."""
    write_text_atomic(path, format_bvh(motion))


def _local_transforms(motion: BvhMotion) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per joint: local rotations (F, 3, 3) and translations (F, 3) in file units."""
    sk = motion.skeleton
    frames = motion.num_frames
    rots, trans = [], []
    for j, sl in enumerate(sk.channel_slices()):
        values = motion.motion[:, sl]
        t = np.broadcast_to(sk.offsets[j], (frames, 3)).copy()
        order, cols = "", []
        for k, name in enumerate(sk.channels[j]):
            if name.endswith("position"):
                t[:, _AXIS[name[0]]] = values[:, k]
            else:
                order += name[0]
                cols.append(k)
        if order:
            rots.append(euler_to_matrix(values[:, cols], order))
        else:
            rots.append(np.broadcast_to(np.eye(3), (frames, 3, 3)))
        trans.append(t)
    return rots, trans


def forward_kinematics(motion: BvhMotion, scale: float = 1.0, rotations: bool = False):
    """World joint positions (F, J_all, 3) times `scale`; with rotations=True also (F, J_all, 3, 3)."""
    sk = motion.skeleton
    local_r, local_t = _local_transforms(motion)
    pos = np.zeros((motion.num_frames, sk.num_joints, 3))
    glob = np.zeros((motion.num_frames, sk.num_joints, 3, 3))
    for j, p in enumerate(sk.parents):
        if p < 0:
            pos[:, j] = local_t[j]
            glob[:, j] = local_r[j]
        else:
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", glob[:, p], local_t[j])
            glob[:, j] = glob[:, p] @ local_r[j]
    pos *= scale
    return (pos, glob) if rotations else pos


def joint_positions_for(skeleton: Skeleton, motion: BvhMotion, scale: float = 1.0) -> np.ndarray:
    """World positions (F, J, 3) of a model skeleton's joints, picked from the BVH by name.

    A model joint named `<parent>Wrist` that the BVH lacks (the remocap preset's duplicate
    wrist slot) takes its parent's position.
    """
    bvh_names = motion.skeleton.names
    lookup = {n: i for i, n in enumerate(bvh_names)}
    picks, missing = [], []
    for j, name in enumerate(skeleton.joint_names):
        if name in lookup:
            picks.append(lookup[name])
            continue
        parent = skeleton.joint_names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else None
        if parent is not None and name == f"{parent}Wrist" and parent in lookup:
            picks.append(lookup[parent])
        else:
            missing.append(name)
    if missing:
        raise BvhError(f"the BVH lacks joints that skeleton {skeleton.name!r} needs: {missing}; "
                       f"the BVH has {list(bvh_names)}. Pick the skeleton preset that matches "
                       "the file (data.skeleton) or rename the joints.")
    return forward_kinematics(motion, scale)[:, picks]


# ---- positions -> channels -----------------------------------------------------------------
def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12), n[..., 0]


def motion_from_positions(template: BvhSkeleton, positions: np.ndarray, scale: float = 1.0,
                          frame_time: float = 1.0 / 30.0) -> BvhMotion:
    """Channels for `template` whose FK points every bone at the given joints (F, J_all, 3) metres.

    Parent first, each joint's rotation is the smallest swing from its child's rest direction
    to the target bone direction (target child - target joint; a best-fit rotation when
    several children have offsets), so bone directions match even when the template's bone
    lengths differ from the targets'. Twist about a single bone is the swing's. NaN targets
    mean unknown: a joint with no known child keeps its parent's orientation, and an unknown
    joint is anchored where the template puts it relative to its parent. The root's
    position channels come from the root target.
    """
    positions = np.asarray(positions, dtype=np.float64)
    sk = template
    if positions.ndim != 3 or positions.shape[1:] != (sk.num_joints, 3):
        raise BvhError(f"positions must have shape (frames, {sk.num_joints}, 3) for this BVH "
                       f"template; got {positions.shape}")
    if not np.isfinite(positions[:, 0]).all():
        raise BvhError(f"the root joint {sk.names[0]!r} needs a finite position on every frame")
    target = positions / scale
    frames = positions.shape[0]
    glob = np.zeros((frames, sk.num_joints, 3, 3))
    pos = np.zeros((frames, sk.num_joints, 3))
    anchor = np.zeros((frames, sk.num_joints, 3))  # target position, or where FK hangs it
    local = np.zeros((frames, sk.num_joints, 3, 3))
    motion = np.zeros((frames, sk.num_channels))
    slices = sk.channel_slices()
    for j in range(sk.num_joints):
        p = sk.parents[j]
        # Translation (file units): root position channels from the target, others the offset.
        t = np.broadcast_to(sk.offsets[j], (frames, 3)).copy()
        if p < 0:
            for axis in range(3):
                if f"{'XYZ'[axis]}position" in sk.channels[j]:
                    t[:, axis] = target[:, 0, axis]
            pos[:, j] = t
            parent_rot = np.broadcast_to(np.eye(3), (frames, 3, 3))
            anchor[:, j] = target[:, j]
        else:
            parent_rot = glob[:, p]
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", parent_rot, t)
            hung = anchor[:, p] + pos[:, j] - pos[:, p]
            anchor[:, j] = np.where(np.isfinite(target[:, j]).all(-1, keepdims=True), target[:, j], hung)
        # Children with non-zero offsets decide this joint's world rotation.
        kids = [c for c in sk.children(j) if np.linalg.norm(sk.offsets[c]) > 1e-9]
        world = np.array(parent_rot)
        if kids:
            rest = np.stack([np.einsum("fab,b->fa", parent_rot, sk.offsets[c]) for c in kids], 1)
            want = np.stack([target[:, c] - anchor[:, j] for c in kids], 1)
            rest_u, _ = _unit(rest)
            want_u, length = _unit(want)
            known = np.isfinite(want_u).all(-1) & (length > 1e-9)
            want_u = np.where(known[..., None], want_u, rest_u)
            if len(kids) == 1:
                swing = matrix_between(rest_u[:, 0], want_u[:, 0])
            else:
                weights = known.astype(np.float64)
                swing = best_rotation(rest_u, want_u, weights)
                few = weights.sum(1) < 2  # one or no known child: a plain swing is exact
                if np.any(few):
                    first = np.argmax(known, axis=1)
                    rows = np.arange(frames)
                    single = matrix_between(rest_u[rows, first], want_u[rows, first])
                    swing = np.where(few[:, None, None], single, swing)
            world = swing @ parent_rot
        glob[:, j] = world
        local[:, j] = np.swapaxes(parent_rot, -1, -2) @ world
        # Channel values.
        order = "".join(c[0] for c in sk.channels[j] if c.endswith("rotation"))
        angles = None
        if order:
            if len(order) != 3:
                if not np.allclose(local[:, j], np.eye(3), atol=1e-6):
                    raise BvhError(f"joint {sk.names[j]!r} has only {len(order)} rotation "
                                   "channel(s) and cannot take the required rotation")
                angles = np.zeros((frames, len(order)))
            else:
                angles = np.degrees(np.unwrap(np.radians(matrix_to_euler(local[:, j], order)), axis=0))
        cols, k = slices[j], 0
        for n, name in enumerate(sk.channels[j]):
            col = cols.start + n
            if name.endswith("position"):
                motion[:, col] = t[:, _AXIS[name[0]]]
            else:
                motion[:, col] = angles[:, k]
                k += 1
    return BvhMotion(sk, float(frame_time), motion)
