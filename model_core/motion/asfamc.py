"""CMU's original motion format: ASF (skeleton) + AMC (per-frame joint angles).

Conventions (the Acclaim ASF/AMC definition as CMU uses it):
- `:units length L` means positions and bone lengths are in units of 1/L inch (CMU: L = 0.45,
  about 0.0564 m); `angle deg` means angles are degrees.
- Every bone has a unit `direction` and `length` in the skeleton's world frame (the rest
  pose), an `axis` (Euler angles, applied in its order, giving the bone's local frame C) and
  its degrees of freedom (`dof rx ry rz` in the listed order).
- A frame's bone rotation is M = R_z @ R_y @ R_x of the values given (x applied first); the
  bone's world rotation is G = G_parent @ C @ M @ C^-1 and its end point is the parent's end
  point plus length * G @ direction. The root has position and rotation channels (`order`).

Positions on the `cmu` model skeleton follow the widely used CMU BVH conversion of the pair
data: a joint sits where its ASF bone starts, and that conversion collapses `thorax` (Neck
coincides with Spine1) and the wrists (the finger and thumb bones start at the wrist).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..skeleton import Skeleton
from .bvh import euler_to_matrix

INCH_M = 0.0254


class AsfAmcError(ValueError):
    """An ASF or AMC file cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class AsfSkeleton:
    """An ASF skeleton: bones parent-first (index 0 is the root) in its rest frame."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    directions: np.ndarray          # (B, 3) unit vectors, world rest frame
    lengths: np.ndarray             # (B,) file units
    axes: np.ndarray                # (B, 3, 3) C per bone
    dofs: tuple[tuple[str, ...], ...]
    root_order: tuple[str, ...]     # e.g. ("TX", "TY", "TZ", "RX", "RY", "RZ")
    root_position: np.ndarray       # (3,)
    root_orientation: np.ndarray    # (3,) degrees
    unit_m: float                   # metres per file length unit

    def index(self, name: str) -> int:
        """Index of a bone by name, with an error listing the bones."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"ASF skeleton has no bone {name!r}; bones are {list(self.names)}") from None


@dataclass(frozen=True)
class AmcMotion:
    """AMC frames: per bone a (F, k) array of its dof values, plus the source fps."""

    values: dict[str, np.ndarray]
    fps: float

    @property
    def num_frames(self) -> int:
        """Number of frames."""
        return int(next(iter(self.values.values())).shape[0]) if self.values else 0


def _axis_matrix(angles: list[float], order: str) -> np.ndarray:
    # "axis ax ay az XYZ": rotations applied in the listed order, the first one first
    return euler_to_matrix(np.array(angles[::-1]), order[::-1])


def _sections(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    current = None
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith(":"):
            key, _, rest = line[1:].partition(" ")
            current = key.lower()
            out.setdefault(current, [])
            if rest.strip():
                out[current].append(rest.strip())
        elif current is not None:
            out[current].append(line)
    return out


def parse_asf(text: str, source: str = "<string>") -> AsfSkeleton:
    """Parse ASF text into an `AsfSkeleton`."""
    sec = _sections(text)
    for need in ("bonedata", "hierarchy", "root"):
        if need not in sec:
            raise AsfAmcError(f"{source}: not an ASF file (no :{need} section)")
    units = {}
    for line in sec.get("units", []):
        parts = line.split()
        if len(parts) >= 2:
            units[parts[0].lower()] = parts[1]
    try:
        length_unit = float(units.get("length", "1.0"))
    except ValueError:
        raise AsfAmcError(f"{source}: ':units length' must be a number, not {units['length']!r}") from None
    if units.get("angle", "deg").lower().startswith("rad"):
        raise AsfAmcError(f"{source}: angles in radians are not supported (':units angle rad')")
    root = {}
    for line in sec["root"]:
        parts = line.split()
        root[parts[0].lower()] = parts[1:]
    bones: list[dict] = []
    bone: dict | None = None
    for line in sec["bonedata"]:
        parts = line.split()
        key = parts[0].lower()
        if key == "begin":
            bone = {"dof": (), "axis": [0.0, 0.0, 0.0], "order": "XYZ"}
        elif key == "end":
            if bone is None or "name" not in bone or "direction" not in bone or "length" not in bone:
                raise AsfAmcError(f"{source}: a bone lacks name, direction or length")
            bones.append(bone)
            bone = None
        elif bone is not None:
            try:
                if key == "name":
                    bone["name"] = parts[1]
                elif key == "direction":
                    bone["direction"] = [float(v) for v in parts[1:4]]
                elif key == "length":
                    bone["length"] = float(parts[1])
                elif key == "axis":
                    bone["axis"] = [float(v) for v in parts[1:4]]
                    bone["order"] = parts[4].upper() if len(parts) > 4 else "XYZ"
                elif key == "dof":
                    bone["dof"] = tuple(p.lower() for p in parts[1:])
            except (ValueError, IndexError):
                raise AsfAmcError(f"{source}: bad bone line {line!r}") from None
    by_name = {b["name"]: b for b in bones}
    children: dict[str, list[str]] = {}
    for line in sec["hierarchy"]:
        parts = line.split()
        if parts[0].lower() in ("begin", "end"):
            continue
        children.setdefault(parts[0], []).extend(parts[1:])
    names, parents = ["root"], [-1]
    queue = ["root"]
    while queue:
        parent = queue.pop(0)
        for child in children.get(parent, []):
            if child not in by_name:
                raise AsfAmcError(f"{source}: hierarchy names bone {child!r} that :bonedata lacks")
            names.append(child)
            parents.append(names.index(parent))
            queue.append(child)
    dirs = np.zeros((len(names), 3))
    lengths = np.zeros(len(names))
    axes = np.broadcast_to(np.eye(3), (len(names), 3, 3)).copy()
    dofs: list[tuple[str, ...]] = [()]
    root_axis = root.get("axis", ["XYZ"])[0].upper()
    axes[0] = _axis_matrix([0.0, 0.0, 0.0], root_axis)
    for i, name in enumerate(names[1:], start=1):
        b = by_name[name]
        d = np.array(b["direction"], dtype=np.float64)
        dirs[i] = d / max(np.linalg.norm(d), 1e-12)
        lengths[i] = b["length"]
        axes[i] = _axis_matrix(b["axis"], b["order"])
        dofs.append(b["dof"])
    order = tuple(v.upper() for v in root.get("order", ["TX", "TY", "TZ", "RX", "RY", "RZ"]))
    position = np.array([float(v) for v in root.get("position", ["0", "0", "0"])][:3])
    orientation = np.array([float(v) for v in root.get("orientation", ["0", "0", "0"])][:3])
    return AsfSkeleton(tuple(names), tuple(parents), dirs, lengths, axes, tuple(dofs), order,
                       position, orientation, INCH_M / length_unit)


def read_asf(path: str | Path) -> AsfSkeleton:
    """Read an ASF file."""
    path = Path(path)
    if not path.is_file():
        raise AsfAmcError(f"ASF file {path} does not exist")
    return parse_asf(path.read_text(encoding="utf-8", errors="replace"), str(path))


def parse_amc(text: str, skeleton: AsfSkeleton, fps: float = 120.0, source: str = "<string>") -> AmcMotion:
    """Parse AMC text for `skeleton` (CMU records at 120 fps; the file does not say)."""
    widths = {n: len(d) for n, d in zip(skeleton.names, skeleton.dofs)}
    widths["root"] = len(skeleton.root_order)
    rows: dict[str, list[list[float]]] = {n: [] for n, w in widths.items() if w}
    frame_count = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#") or line.startswith(":"):
            continue
        parts = line.split()
        if len(parts) == 1 and parts[0].isdigit():
            frame_count += 1
            for name, values in rows.items():  # a bone the frame skipped keeps its last value
                if len(values) < frame_count - 1:
                    raise AsfAmcError(f"{source}:{lineno}: frame {frame_count - 1} lacks bone {name!r}")
            continue
        name = parts[0]
        if name not in widths:
            raise AsfAmcError(f"{source}:{lineno}: bone {name!r} is not in the ASF skeleton")
        if frame_count == 0:
            raise AsfAmcError(f"{source}:{lineno}: bone values before the first frame number")
        try:
            vals = [float(v) for v in parts[1:]]
        except ValueError:
            raise AsfAmcError(f"{source}:{lineno}: non-numeric value in {line!r}") from None
        if len(vals) != widths[name]:
            raise AsfAmcError(f"{source}:{lineno}: bone {name!r} has {len(vals)} values, the ASF "
                              f"gives it {widths[name]} dofs")
        if name in rows:
            rows[name].append(vals)
    if frame_count == 0:
        raise AsfAmcError(f"{source}: no frames in the AMC file")
    values = {}
    for name, vals in rows.items():
        if len(vals) != frame_count:
            raise AsfAmcError(f"{source}: bone {name!r} has values on {len(vals)} of "
                              f"{frame_count} frames")
        values[name] = np.asarray(vals, dtype=np.float64)
    return AmcMotion(values, float(fps))


def read_amc(path: str | Path, skeleton: AsfSkeleton, fps: float = 120.0) -> AmcMotion:
    """Read an AMC file for an ASF skeleton."""
    path = Path(path)
    if not path.is_file():
        raise AsfAmcError(f"AMC file {path} does not exist")
    return parse_amc(path.read_text(encoding="utf-8", errors="replace"), skeleton, fps, str(path))


def _dof_matrix(values: np.ndarray, dofs: tuple[str, ...]) -> np.ndarray:
    """(F, 3, 3) M = R_z @ R_y @ R_x of a bone's dof values (missing axes are zero)."""
    angles = np.zeros((values.shape[0], 3))
    for k, d in enumerate(dofs):
        if d in ("rx", "ry", "rz"):
            angles[:, "xyz".index(d[1])] = values[:, k]
    return euler_to_matrix(angles[:, ::-1], "ZYX")


def bone_end_positions(skeleton: AsfSkeleton, motion: AmcMotion,
                       collapse: tuple[str, ...] = ()) -> np.ndarray:
    """World end points (F, B, 3) of every bone in metres (index 0: the root position).

    collapse: bones whose length is taken as zero (their children start where they start).
    """
    frames = motion.num_frames
    nb = len(skeleton.names)
    pos = np.zeros((frames, nb, 3))
    glob = np.zeros((frames, nb, 3, 3))
    root_vals = motion.values.get("root", np.zeros((frames, len(skeleton.root_order))))
    trans = np.tile(skeleton.root_position, (frames, 1))
    rot_dofs = []
    rot_vals = []
    for k, ch in enumerate(skeleton.root_order):
        if ch in ("TX", "TY", "TZ"):
            trans[:, "XYZ".index(ch[1])] = root_vals[:, k]
        else:
            rot_dofs.append(ch.lower())
            rot_vals.append(root_vals[:, k])
    root_m = _dof_matrix(np.stack(rot_vals, -1) if rot_vals else np.zeros((frames, 0)), tuple(rot_dofs))
    c0 = skeleton.axes[0]
    glob[:, 0] = c0 @ root_m @ c0.T
    pos[:, 0] = trans
    for i in range(1, nb):
        p = skeleton.parents[i]
        c = skeleton.axes[i]
        vals = motion.values.get(skeleton.names[i])
        local = _dof_matrix(vals, skeleton.dofs[i]) if vals is not None else np.eye(3)
        glob[:, i] = glob[:, p] @ c @ local @ c.T
        length = 0.0 if skeleton.names[i] in collapse else skeleton.lengths[i]
        pos[:, i] = pos[:, p] + length * np.einsum("fab,b->fa", glob[:, i], skeleton.directions[i])
    return pos * skeleton.unit_m


# model joint of the `cmu` preset -> the ASF bone whose end point it is ("root": the root)
CMU_JOINT_FROM_BONE = {
    "Hips": "root", "LHipJoint": "root", "LeftUpLeg": "lhipjoint", "LeftLeg": "lfemur",
    "LeftFoot": "ltibia", "LeftToeBase": "lfoot", "RHipJoint": "root", "RightUpLeg": "rhipjoint",
    "RightLeg": "rfemur", "RightFoot": "rtibia", "RightToeBase": "rfoot",
    "LowerBack": "root", "Spine": "lowerback", "Spine1": "upperback", "Neck": "thorax",
    "Neck1": "lowerneck", "Head": "upperneck",
    "LeftShoulder": "thorax", "LeftArm": "lclavicle", "LeftForeArm": "lhumerus",
    "LeftHand": "lradius", "LeftHandIndex1": "lhand", "LeftHandIndex1End": "lfingers",
    "LThumbEnd": "lthumb",
    "RightShoulder": "thorax", "RightArm": "rclavicle", "RightForeArm": "rhumerus",
    "RightHand": "rradius", "RightHandIndex1": "rhand", "RightHandIndex1End": "rfingers",
    "RThumbEnd": "rthumb",
}
# bones the CMU BVH conversion of the pair data has no length for
CMU_BVH_COLLAPSED = ("thorax", "lwrist", "rwrist")


def joint_positions_from_amc(model: Skeleton, skeleton: AsfSkeleton, motion: AmcMotion) -> np.ndarray:
    """World positions (F, J, 3) in metres of the `cmu` model skeleton's joints, Y up."""
    missing = [n for n in model.joint_names if n not in CMU_JOINT_FROM_BONE
               or CMU_JOINT_FROM_BONE[n] not in skeleton.names]
    if missing:
        raise AsfAmcError(f"skeleton {model.name!r} joints {missing} have no ASF bone; ASF/AMC "
                          "data is read onto the 'cmu' skeleton preset")
    ends = bone_end_positions(skeleton, motion, collapse=CMU_BVH_COLLAPSED)
    return ends[:, [skeleton.index(CMU_JOINT_FROM_BONE[n]) for n in model.joint_names]]
