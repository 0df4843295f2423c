"""
Free-space components per orientation, and their linking across orientations.

Per orientation the free voxels are labelled into 26-connected components (cc3d).  A
component that touches the box boundary reaches "infinity"; all of those are one node,
``INFINITY``.  The others (bounded components) are kept sparsely: the flat indices of
their voxels and their labels.  The full free mask is kept bit-packed so that a
neighbouring orientation can ask "is this voxel free here?" cheaply.

Two components of neighbouring orientations are linked when they share a free voxel: the
object can rotate from one to the other at that position.  Union-find over the
(orientation, component) nodes then gives the connected components of the discretised
6-D free space.
"""

from __future__ import annotations

from dataclasses import dataclass

import cc3d
import numpy as np


@dataclass(frozen=True)
class OrientationSlice:
    """
    The free space of one orientation, summarised.

    Attributes
    ----------
    free_bits : bit-packed free mask (``np.packbits`` of the C-order flattened grid).
    bounded_index : sorted flat voxel indices of the voxels in bounded components.
    bounded_label : label (0 … ``n_bounded - 1``) of each of those voxels.
    n_bounded : number of bounded components.
    has_unbounded : whether some free voxel touches the box boundary.
    free_count : number of free voxels.

    """

    free_bits: np.ndarray
    bounded_index: np.ndarray
    bounded_label: np.ndarray
    n_bounded: int
    has_unbounded: bool
    free_count: int

    @property
    def nbytes(self) -> int:
        return int(self.free_bits.nbytes + self.bounded_index.nbytes + self.bounded_label.nbytes)

    def is_free(self, flat_index: np.ndarray) -> np.ndarray:
        idx = np.asarray(flat_index, dtype=np.int64)
        return ((self.free_bits[idx >> 3] >> (7 - (idx & 7))) & 1).astype(bool)

    def label_at(self, flat_index: np.ndarray) -> np.ndarray:
        """Bounded label at each voxel, or -1 (unbounded-free or blocked)."""
        idx = np.asarray(flat_index, dtype=np.int64)
        if len(self.bounded_index) == 0:
            return np.full(len(idx), -1, dtype=np.int32)
        pos = np.minimum(np.searchsorted(self.bounded_index, idx), len(self.bounded_index) - 1)
        return np.where(self.bounded_index[pos] == idx, self.bounded_label[pos], -1)


def summarize(blocked: np.ndarray) -> OrientationSlice:
    """Label the free voxels of one orientation (26-connectivity) and summarise them."""
    free = ~blocked
    labels, n = cc3d.connected_components(free, connectivity=26, return_N=True)
    boundary = np.unique(np.concatenate([
        labels[0].ravel(), labels[-1].ravel(), labels[:, 0].ravel(), labels[:, -1].ravel(),
        labels[:, :, 0].ravel(), labels[:, :, -1].ravel()]))
    boundary = boundary[boundary > 0]
    is_bounded = np.ones(n + 1, dtype=bool)
    is_bounded[0] = False
    is_bounded[boundary] = False
    n_bounded = int(is_bounded.sum())
    flat = labels.ravel()
    if n_bounded:
        remap = np.full(n + 1, -1, dtype=np.int32)
        remap[is_bounded] = np.arange(n_bounded, dtype=np.int32)
        lab = remap[flat]
        index = np.flatnonzero(lab >= 0)
        label = lab[index]
    else:
        index = np.zeros(0, dtype=np.int64)
        label = np.zeros(0, dtype=np.int32)
    return OrientationSlice(np.packbits(free.ravel()), index.astype(np.int64),
                            label.astype(np.int32),
                            n_bounded, bool(len(boundary)), int(free.sum()))


class UnionFind:
    """Disjoint sets over integer nodes 0 … n-1 (path halving, union by size)."""

    def __init__(self, n: int):
        self.parent = np.arange(n, dtype=np.int64)
        self.size = np.ones(n, dtype=np.int64)

    def find(self, a: int) -> int:
        parent = self.parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return int(a)

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return
        if self.size[ra] < self.size[rb]:
            ra, rb = rb, ra
        self.parent[rb] = ra
        self.size[ra] += self.size[rb]

    def roots(self) -> np.ndarray:
        return np.array([self.find(i) for i in range(len(self.parent))], dtype=np.int64)


class ComponentGraph:
    """
    Nodes ``(orientation, bounded component)`` plus one ``infinity`` node, and their links.

    ``slices[i]`` is the :class:`OrientationSlice` of orientation ``i`` (``None`` when it was
    not evaluated; such orientations take part in no link).
    """

    def __init__(self, slices: list[OrientationSlice | None], edges: np.ndarray):
        self.slices = slices
        counts = np.array([s.n_bounded if s is not None else 0 for s in slices], dtype=np.int64)
        self.offset = np.concatenate([[0], np.cumsum(counts)])
        self.infinity = int(self.offset[-1])
        self.uf = UnionFind(self.infinity + 1)
        for i, j in np.asarray(edges, dtype=np.int64).reshape(-1, 2):
            self._link(int(i), int(j))
            self._link(int(j), int(i))

    def node(self, orientation: int, label: int) -> int:
        """Node id of bounded component ``label`` of ``orientation`` (label -1: infinity)."""
        return self.infinity if label < 0 else int(self.offset[orientation] + label)

    def _link(self, i: int, j: int) -> None:
        """Link every bounded component of ``i`` with what its voxels are in ``j``."""
        si, sj = self.slices[i], self.slices[j]
        if si is None or sj is None or si.n_bounded == 0:
            return
        idx = si.bounded_index
        lab_j = sj.label_at(idx)
        in_bounded = lab_j >= 0
        to_inf = ~in_bounded & sj.is_free(idx)
        if in_bounded.any():
            # distinct (label in i, label in j) pairs, by counting keys (no sort)
            key = si.bounded_label[in_bounded].astype(np.int64) * sj.n_bounded + lab_j[in_bounded]
            for k in np.flatnonzero(np.bincount(key, minlength=si.n_bounded * sj.n_bounded)):
                a, b = divmod(int(k), sj.n_bounded)
                self.uf.union(self.node(i, a), self.node(j, b))
        if to_inf.any():
            for a in np.flatnonzero(np.bincount(si.bounded_label[to_inf], minlength=si.n_bounded)):
                self.uf.union(self.node(i, int(a)), self.infinity)

    def component_count(self) -> int:
        """Distinct components of the linked free space (the unbounded one included if present)."""
        has_inf = any(s is not None and s.has_unbounded for s in self.slices)
        roots = self.uf.roots()
        inf_root = roots[self.infinity]
        bounded_roots = set(roots[: self.infinity].tolist()) - {int(inf_root)}
        return len(bounded_roots) + (1 if has_inf else 0)

    def same(self, a: int, b: int) -> bool:
        return self.uf.find(a) == self.uf.find(b)

    def members(self, node: int) -> list[tuple[int, int]]:
        """(orientation, label) pairs of the bounded nodes in ``node``'s component."""
        root = self.uf.find(node)
        out = []
        for i, s in enumerate(self.slices):
            if s is None:
                continue
            for lab in range(s.n_bounded):
                if self.uf.find(self.node(i, lab)) == root:
                    out.append((i, lab))
        return out
