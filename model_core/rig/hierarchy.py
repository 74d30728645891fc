"""RigHierarchy: one rig or BVH hierarchy as plain arrays (names parent-first, parents, rest heads)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RigHierarchy:
    """Bone/joint names in parent-first order, their parents and rest-pose positions.

    heads are in the rig's own space (Blender: armature space; BVH: file units, any up axis);
    tails are the bone tails where known (Blender bones), None for BVH joints, whose leaves
    are end sites. deform marks the bones that move the mesh, where known.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    heads: np.ndarray
    tails: np.ndarray | None = None
    deform: tuple[bool, ...] | None = None  # Blender's use_deform where known (False: IK/control)
    _index: dict = field(init=False, repr=False, compare=False)
    _children: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        parents = tuple(int(p) for p in self.parents)
        heads = np.asarray(self.heads, dtype=np.float64).reshape(-1, 3) if len(names) else np.zeros((0, 3))
        if len(parents) != len(names) or heads.shape[0] != len(names):
            raise ValueError(f"rig hierarchy: {len(names)} names, {len(parents)} parents and "
                             f"{heads.shape[0]} heads; they must match")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"rig hierarchy: bone names are not unique ({dup})")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise ValueError(f"rig hierarchy: bone {names[i]!r} has parent index {p}; bones "
                                 "must be listed parents first")
        tails = None
        if self.tails is not None:
            tails = np.asarray(self.tails, dtype=np.float64).reshape(-1, 3)
            if tails.shape != heads.shape:
                raise ValueError(f"rig hierarchy: tails {tails.shape} do not match heads {heads.shape}")
        deform = None
        if self.deform is not None:
            deform = tuple(bool(d) for d in self.deform)
            if len(deform) != len(names):
                raise ValueError(f"rig hierarchy: {len(deform)} deform flags for {len(names)} bones")
        children = [[] for _ in names]
        for i, p in enumerate(parents):
            if p >= 0:
                children[p].append(i)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "heads", heads)
        object.__setattr__(self, "tails", tails)
        object.__setattr__(self, "deform", deform)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})
        object.__setattr__(self, "_children", tuple(tuple(c) for c in children))

    @property
    def num_bones(self) -> int:
        """Number of bones (joints, end sites included for BVH)."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of a bone by name (KeyError naming the rig's bones)."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"the rig has no bone {name!r}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def children(self, i: int) -> tuple[int, ...]:
        """Direct children of bone i, in listed order."""
        return self._children[i]

    def parent_name(self, name: str) -> str | None:
        """Name of a bone's parent, or None for a root."""
        p = self.parents[self.index(name)]
        return self.names[p] if p >= 0 else None

    def height(self) -> float:
        """The largest extent of the rest pose along any axis (heads and tails)."""
        pts = self.heads if self.tails is None else np.concatenate([self.heads, self.tails])
        return float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0

    def deforming(self) -> "RigHierarchy":
        """The deforming bones alone, each under its nearest deforming ancestor (a full control
        rig's DEF bones without its ORG/MCH/IK bones); the rig itself where flags are unknown."""
        if self.deform is None or all(self.deform) or not any(self.deform):
            return self
        keep = [i for i, d in enumerate(self.deform) if d]
        new = {old: k for k, old in enumerate(keep)}
        parents = []
        for i in keep:
            p = self.parents[i]
            while p >= 0 and not self.deform[p]:
                p = self.parents[p]
            parents.append(new[p] if p >= 0 else -1)
        tails = None if self.tails is None else self.tails[keep]
        return RigHierarchy(tuple(self.names[i] for i in keep), tuple(parents), self.heads[keep], tails)

    def tail_point(self, i: int) -> tuple[str, bool] | None:
        """Where bone i's tail is: (bone, True) where tails are known, else the head of its only
        child (an end site in a BVH) as (child, False); None when there is no such point."""
        if self.tails is not None:
            return self.names[i], True
        kids = self._children[i]
        if len(kids) == 1 and np.linalg.norm(self.heads[kids[0]] - self.heads[i]) > 1e-9:
            return self.names[kids[0]], False
        return None
