"""
Rasterising the C-obstacle of one object orientation into a voxel grid.

For a fixed orientation ``R`` the C-obstacle (the reference-point positions at which the
object overlaps the hand) is the union over robot pieces ``P`` and object parts ``O_k`` of
the Minkowski sums ``P ⊕ (−R·O_k)``.  Each such sum of two convex polytopes is a convex
polytope given exactly by half-spaces (:func:`cage_ros.engine.geometry.minkowski_halfspaces`), so
its intersection with a column of voxel centres (fixed x, y) is a z-interval computed in
closed form.  Intervals are accumulated in a difference array and summed along z: the
cost is per column, not per voxel (the columns of all pairs are computed by the compiled
``_kernels.polytope_intervals`` when it is built; :func:`_add_polytope_intervals` is the
same arithmetic in numpy).

Spheres (robot spheres, sphere objects) are tested voxel by voxel inside their bounding
boxes with exact distances (:class:`cage_ros.engine.geometry.PieceSet`, compiled; no
temporaries beyond the grid); mesh objects also fill their interior by ray parity.

The nominal test classifies a voxel by its *centre* (the paper's method).  An optional
``grow`` margin (metres) enlarges every C-obstacle by that distance in the parts that use
half-spaces (used by callers that want an under- or over-approximation).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .geometry import (
    ConvexPiece,
    HandGeometry,
    minkowski_halfspaces,
    pair_halfspace_table,
    piece_set,
    PieceSet,
    point_piece_distance,
)
from .objects import ObjectShape

_NZ_EPS = 1e-12


@dataclass(frozen=True)
class VoxelGrid:
    """
    A cubic box of cubic voxels in the hand's base frame.

    Voxel ``(i, j, k)`` has its centre at ``origin + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``
    (metres); arrays over the grid are indexed ``[i, j, k]`` = ``[x, y, z]``.
    """

    origin: tuple[float, float, float]
    voxel_size: float
    shape: tuple[int, int, int]

    @staticmethod
    def cube(center, box_size: float, voxel_size: float) -> 'VoxelGrid':
        """
        Return a cube of edge ``box_size`` centred on ``center``.

        ``round(box/voxel)`` voxels a side.
        """
        if not (math.isfinite(voxel_size) and voxel_size > 0):
            raise ValueError(f'voxel_size must be finite and > 0 (metres), got {voxel_size}')
        if not (math.isfinite(box_size) and box_size > 0):
            raise ValueError(f'box_size must be finite and > 0 (metres), got {box_size}')
        n = int(round(box_size / voxel_size))
        if n < 3:
            raise ValueError(f'box_size {box_size} m holds fewer than 3 voxels of {voxel_size} m')
        c = np.asarray(center, dtype=float)
        edge = n * voxel_size
        return VoxelGrid(tuple(float(v) for v in c - edge / 2), float(voxel_size), (n, n, n))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def edge_length(self) -> float:
        """Edge of the box along x (metres); the boxes users ask for are cubes."""
        return self.shape[0] * self.voxel_size

    @property
    def upper(self) -> np.ndarray:
        """Return the box's corner opposite ``origin`` (metres)."""
        return np.asarray(self.origin) + np.asarray(self.shape) * self.voxel_size

    def crop(self, lo, hi) -> 'VoxelGrid':
        """
        Return the sub-grid on the same voxel lattice that covers ``[lo, hi]``.

        (clipped to this box).
        """
        o, h = np.asarray(self.origin), self.voxel_size
        a = np.clip(np.floor((np.asarray(lo, float) - o) / h).astype(int), 0,
                    np.asarray(self.shape))
        b = np.clip(np.ceil((np.asarray(hi, float) - o) / h).astype(int), 0,
                    np.asarray(self.shape))
        b = np.maximum(b, a + 1)
        return VoxelGrid(tuple(float(v) for v in o + a * h), h, tuple(int(v) for v in b - a))

    def axis_centres(self, axis: int) -> np.ndarray:
        return self.origin[axis] + (np.arange(self.shape[axis]) + 0.5) * self.voxel_size

    def centre(self, index) -> np.ndarray:
        """Centre (metres) of voxel ``index`` (3,) or of each row of (M, 3) indices."""
        idx = np.asarray(index, dtype=float)
        return np.asarray(self.origin) + (idx + 0.5) * self.voxel_size

    def index_of(self, point) -> tuple[int, int, int] | None:
        """Return the voxel holding ``point``, or ``None`` outside the box."""
        idx = np.floor((np.asarray(point,
                                   dtype=float) - self.origin) / self.voxel_size).astype(int)
        if np.any(idx < 0) or np.any(idx >= np.asarray(self.shape)):
            return None
        return int(idx[0]), int(idx[1]), int(idx[2])

    def index_range(self, lo: float, hi: float, axis: int) -> tuple[int, int]:
        """Return the indices ``[a, b)`` of the voxels centred in ``[lo, hi]`` along ``axis``."""
        o, h, n = self.origin[axis], self.voxel_size, self.shape[axis]
        a = max(0, int(math.ceil((lo - o) / h - 0.5)))
        b = min(n, int(math.floor((hi - o) / h - 0.5)) + 1)
        return a, max(a, b)

    def contains_box(self, lo, hi) -> bool:
        o = np.asarray(self.origin)
        return bool(np.all(np.asarray(lo) >= o) and np.all(np.asarray(hi) <= self.upper))


#: objects with more parts than this (meshes) are rasterised pair by pair, not from one
#: stacked half-space table (whose size grows with pieces x parts)
PAIR_TABLE_MAX_PARTS = 4


def rasterize(hand: HandGeometry, obj: ObjectShape, rotation: np.ndarray, grid: VoxelGrid,
              grow: float = 0.0) -> np.ndarray:
    """
    Return the C-obstacle of ``obj`` at orientation ``rotation`` as a boolean grid.

    (True = blocked).

    A voxel is blocked when its centre lies in the C-obstacle grown by ``grow`` metres
    (``grow = 0``: the paper's cell-centre test).
    """
    rotation = np.asarray(rotation, dtype=float)
    counts = np.zeros((grid.shape[0], grid.shape[1], grid.shape[2] + 1), dtype=np.int32)
    if obj.is_sphere:
        blocked = np.zeros(grid.shape, dtype=bool)
        if hand.pieces:  # compiled, or chunked numpy: memory bounded by the grid itself
            piece_set(hand).raster(grid, obj.radius + grow, obj.radius + grow, 1, blocked)
        for sphere in hand.spheres:
            _ball(blocked, sphere[:3], sphere[3] + obj.radius + grow, grid)
        return blocked
    if hand.pieces and len(obj.parts) > PAIR_TABLE_MAX_PARTS:  # a mesh: pair by pair, small memory
        for piece in hand.pieces:
            for part in obj.parts:
                _add_polytope_intervals(counts, piece, part, rotation, grid, grow)
    elif hand.pieces and _compiled_intervals() is not None:
        _all_polytope_intervals(counts, hand, obj, rotation, grid, grow)
    elif hand.pieces:
        table = pair_halfspace_table(hand.pieces, obj.parts, rotation)
        k = 0
        for piece in hand.pieces:
            for part in obj.parts:
                normals, offsets = table.pair(k)
                k += 1
                # the table's last six rows (the bounding box) add nothing to the intersection
                _add_polytope_intervals(counts, piece, part, rotation, grid, grow,
                                        (normals[:-6], offsets[:-6]))
    blocked = np.cumsum(counts, axis=2, dtype=np.int32)[:, :, :-1] > 0
    for sphere in hand.spheres:
        for part in obj.parts:
            _robot_sphere(blocked, sphere[:3], sphere[3] + grow, part, rotation, grid)
    if len(obj.solid_triangles):
        for piece in hand.pieces:
            _solid_interior(blocked, piece.vertices[0], obj.solid_triangles, rotation, grid)
        for sphere in hand.spheres:
            _solid_interior(blocked, sphere[:3], obj.solid_triangles, rotation, grid)
    return blocked


def _compiled_intervals():
    from . import geometry

    return None if geometry._compiled is None else getattr(geometry._compiled,
                                                           'polytope_intervals', None)


def _all_polytope_intervals(counts: np.ndarray, hand: HandGeometry, obj: ObjectShape,
                            rotation: np.ndarray, grid: VoxelGrid, grow: float) -> None:
    """
    Add the intervals of every (piece, part) pair at once, compiled.

    :func:`_add_polytope_intervals` for every (piece, part) pair of the stacked half-space
    table at once, compiled (``_kernels.polytope_intervals``: the same arithmetic, column by
    column; the Python cost was per pair — 27 000 mesh triangles took seconds per
    orientation).
    """
    table = pair_halfspace_table(hand.pieces, obj.parts, rotation)
    pbox = piece_set(hand).box
    n_parts = len(obj.parts)
    prot = [part.vertices @ rotation.T for part in obj.parts]
    pmin = np.array([p.min(axis=0) for p in prot])
    pmax = np.array([p.max(axis=0) for p in prot])
    lo = (pbox[:, None, :3] - pmax[None]) - grow          # (pieces, parts, 3), pair-major
    hi = (pbox[:, None, 3:] - pmin[None]) + grow
    box = np.ascontiguousarray(np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]],
                                        axis=-1).reshape(-1, 4))
    ends = np.asarray(table.ends, dtype=np.int64) - 6  # the last six rows: the bounding box
    assert len(box) == len(ends) == len(hand.pieces) * n_parts
    _compiled_intervals()(np.ascontiguousarray(table.normals), np.ascontiguousarray(table.offsets),
                          np.asarray(table.starts, dtype=np.int64), np.ascontiguousarray(ends),
                          box,
                          np.asarray(grid.origin, dtype=float), float(grid.voxel_size),
                          np.asarray(grid.shape, dtype=np.int64), float(grow), counts)


def _add_polytope_intervals(counts: np.ndarray, piece: ConvexPiece, part: ConvexPiece,
                            rotation: np.ndarray, grid: VoxelGrid, grow: float,
                            halfspaces=None) -> None:
    """
    Add the z intervals of the C-obstacle ``piece ⊕ (−R·part)`` (grown by ``grow``) to ``counts``.

    ``halfspaces``: its ``(normals, offsets)`` if already computed (rows with an infinite offset
    constrain nothing).
    """
    normals, offsets = (minkowski_halfspaces(piece, part, rotation) if halfspaces is None
                        else halfspaces)
    offsets = offsets + grow
    part_rot = part.vertices @ rotation.T
    lo = piece.vertices.min(axis=0) - part_rot.max(axis=0) - grow
    hi = piece.vertices.max(axis=0) - part_rot.min(axis=0) + grow
    ia, ib = grid.index_range(lo[0], hi[0], 0)
    ja, jb = grid.index_range(lo[1], hi[1], 1)
    if ia >= ib or ja >= jb:
        return
    xs = grid.axis_centres(0)[ia:ib]
    ys = grid.axis_centres(1)[ja:jb]
    # rhs[c, m] = h_m - n_m,x * x_c - n_m,y * y_c ; the constraint is n_m,z * z <= rhs
    rhs = (
        offsets[None, None, :]
        - xs[:, None, None] * normals[:, 0]
        - ys[None, :, None] * normals[:, 1]
    )
    nz = normals[:, 2]
    up, down, flat = nz > _NZ_EPS, nz < -_NZ_EPS, np.abs(nz) <= _NZ_EPS
    zhi = np.min(rhs[..., up] / nz[up], axis=2) if up.any() else np.full(rhs.shape[:2], np.inf)
    zlo = np.max(rhs[..., down] / nz[down],
                 axis=2) if down.any() else np.full(rhs.shape[:2], -np.inf)
    feasible = np.all(rhs[..., flat] >= 0, axis=2) if flat.any() else np.ones(rhs.shape[:2], bool)
    o, h, n = grid.origin[2], grid.voxel_size, grid.shape[2]
    with np.errstate(invalid='ignore'):
        klo = np.ceil((zlo - o) / h - 0.5)
        khi = np.floor((zhi - o) / h - 0.5)
    klo = np.clip(np.nan_to_num(klo, nan=n, posinf=n, neginf=0), 0, n).astype(np.int64)
    khi = np.clip(np.nan_to_num(khi, nan=-1, posinf=n - 1, neginf=-1), -1, n - 1).astype(np.int64)
    ok = feasible & (klo <= khi)
    ci, cj = np.nonzero(ok)
    if len(ci) == 0:
        return
    gi, gj = ci + ia, cj + ja
    counts[gi, gj, klo[ci, cj]] += 1
    counts[gi, gj, khi[ci, cj] + 1] -= 1


def box_slices(grid: VoxelGrid, lo, hi):
    """
    Index slices and centres (N, 3) of the voxels of ``grid`` whose centres lie in ``[lo, hi]``.

    ``(None, None)`` when there are none.
    """
    ranges = [grid.index_range(lo[a], hi[a], a) for a in range(3)]
    if any(a >= b for a, b in ranges):
        return None, None
    sl = tuple(slice(a, b) for a, b in ranges)
    axes = [grid.axis_centres(a)[ranges[a][0]:ranges[a][1]] for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    return sl, pts


def _ball(blocked: np.ndarray, centre, radius: float, grid: VoxelGrid) -> None:
    c = np.asarray(centre, dtype=float)
    sl, pts = box_slices(grid, c - radius, c + radius)
    if sl is None:
        return
    blocked[sl] |= (np.linalg.norm(pts - c, axis=1) <= radius).reshape(blocked[sl].shape)


def _robot_sphere(blocked, centre, radius, part: ConvexPiece, rotation, grid) -> None:
    """Positions x where the ball (centre, radius) meets ``x + R·part``."""
    c = np.asarray(centre, dtype=float)
    part_rot = part.vertices @ rotation.T
    sl, pts = box_slices(grid, c - part_rot.max(axis=0) - radius,
                         c - part_rot.min(axis=0) + radius)
    if sl is None:
        return
    local = (c - pts) @ rotation  # R^T (c - x), row-vector form
    d = PieceSet([part]).distances(local)  # compiled; point_piece_distance over all at once
    # took gigabytes at 1 mm voxels (issue 14)
    blocked[sl] |= (d <= radius).reshape(blocked[sl].shape)


def _solid_interior(blocked, point, tris: np.ndarray, rotation, grid: VoxelGrid) -> None:
    """
    Positions x at which the robot ``point`` lies inside the closed mesh ``x + R·tris``.

    That set is the mesh reflected, rotated and moved: ``point − R·solid``; it is filled
    column by column by ray parity.
    """
    p = np.asarray(point, dtype=float)
    t = p - tris @ rotation.T  # (T, 3, 3)
    lo, hi = t.reshape(-1, 3).min(axis=0), t.reshape(-1, 3).max(axis=0)
    ia, ib = grid.index_range(lo[0], hi[0], 0)
    ja, jb = grid.index_range(lo[1], hi[1], 1)
    if ia >= ib or ja >= jb:
        return
    o, h, n = grid.origin[2], grid.voxel_size, grid.shape[2]
    toggles = np.zeros((ib - ia, jb - ja, n + 1), dtype=np.int32)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    for k in range(len(t)):
        tlo = np.minimum(np.minimum(a[k], b[k]), c[k])
        thi = np.maximum(np.maximum(a[k], b[k]), c[k])
        xa, xb = grid.index_range(tlo[0], thi[0], 0)
        ya, yb = grid.index_range(tlo[1], thi[1], 1)
        xa, xb, ya, yb = max(xa, ia), min(xb, ib), max(ya, ja), min(yb, jb)
        if xa >= xb or ya >= yb:
            continue
        X, Y = np.meshgrid(grid.axis_centres(0)[xa:xb], grid.axis_centres(1)[ya:yb], indexing='ij')
        # barycentric coordinates of (X, Y) in the projected triangle
        d = (b[k, 1] - c[k, 1]) * (a[k, 0] - c[k, 0]) + (c[k, 0] - b[k, 0]) * (a[k, 1] - c[k, 1])
        if abs(d) < 1e-30:
            continue  # a triangle seen edge-on contributes no crossing
        l1 = ((b[k, 1] - c[k, 1]) * (X - c[k, 0]) + (c[k, 0] - b[k, 0]) * (Y - c[k, 1])) / d
        l2 = ((c[k, 1] - a[k, 1]) * (X - c[k, 0]) + (a[k, 0] - c[k, 0]) * (Y - c[k, 1])) / d
        l3 = 1.0 - l1 - l2
        # half-open rule so that a column through a shared edge counts one crossing
        hit = (l1 > 0) & (l2 > 0) & (l3 >= 0)
        if not hit.any():
            continue
        z = l1 * a[k, 2] + l2 * b[k, 2] + l3 * c[k, 2]
        kk = np.clip(np.ceil((z - o) / h - 0.5), 0, n).astype(np.int64)
        hi_, hj = np.nonzero(hit)
        np.add.at(toggles, (hi_ + xa - ia, hj + ya - ja, kk[hi_, hj]), 1)
    inside = (np.cumsum(toggles, axis=2)[:, :, :-1] % 2) == 1
    blocked[ia:ib, ja:jb, :] |= inside


def point_in_collision(hand: HandGeometry, obj: ObjectShape, position, rotation) -> bool:
    """
    Tell exactly whether the object at ``position`` / ``rotation`` overlaps the hand.

    Touching counts as overlap (closed sets), as in the rasteriser.
    """
    x = np.asarray(position, dtype=float)
    r = np.asarray(rotation, dtype=float)
    if obj.is_sphere:
        if hand.pieces:
            if piece_set(hand).distances(x[None])[0] <= obj.radius:
                return True
        return bool(len(hand.spheres) and np.any(
            np.linalg.norm(hand.spheres[:, :3] - x, axis=1) <= hand.spheres[:, 3] + obj.radius))
    if hand.pieces:
        # exact pair tests only for the pieces whose C-obstacle's bounding box (an exact
        # superset of it: the last six rows of the pair's half-spaces) holds x
        box = piece_set(hand).box
        for part in obj.parts:
            pr = part.vertices @ r.T
            near = np.all((box[:, :3] - pr.max(axis=0) <= x) & (x <= box[:, 3:] - pr.min(axis=0)),
                          axis=1)
            for i in np.flatnonzero(near):
                n, h = minkowski_halfspaces(hand.pieces[i], part, r)
                if np.all(n @ x <= h):
                    return True
    for sphere in hand.spheres:
        local = (sphere[:3] - x) @ r
        for part in obj.parts:
            if point_piece_distance(local[None], part)[0] <= sphere[3]:
                return True
    if len(obj.solid_triangles):
        from .objects import point_in_mesh

        probes = [p.vertices[0] for p in hand.pieces] + [s[:3] for s in hand.spheres]
        if probes:
            local = (np.asarray(probes) - x) @ r
            if np.any(point_in_mesh(local, obj.solid_triangles)):
                return True
    return False
