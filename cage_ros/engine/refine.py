"""
Local refinement for certified CAGED proofs (see ``docs/method.md``, section 6).

An *over-approximation of free space* (a cell is marked blocked only when every
configuration in it overlaps the hand), so a bounded component is a proof.

**Refined inscribed ball (voxels, orientation-free).**  The coarse ball test
(:func:`cage_ros.engine.certify.ball_blocked`) blocks a voxel of edge ``h`` when its eight corners
lie within the inscribed radius ``r`` of one convex hand piece (the set of such points is
convex, so then every position in the voxel puts that piece's point inside the object,
whatever the orientation).  Near a passage narrower than ``2r`` by less than a voxel the
coarse wall has holes.  :func:`refined_ball_proof` replaces a *patch* ``P`` of coarse free
voxels by ``m³`` sub-voxels each (edge ``h/m``) and applies the same corner test to each
sub-voxel.  The cells are then a tiling of the box by closed cubes: coarse cells outside
``P``, fine cells inside it.  Soundness of the linking:

* two coarse cells touch iff they are 26-neighbours (labelled by cc3d with ``P`` marked
  blocked, so no coarse component passes through the patch);
* two fine cells touch iff they are 26-neighbours on the fine lattice;
* a fine cell ``f`` touches a coarse cell ``u`` iff some fine-lattice sub-cube of ``u`` is a
  26-neighbour of ``f`` (``u`` is the union of its ``m³`` closed sub-cubes): every free fine
  cell is linked to the coarse component of each such ``u`` — in particular the free fine
  cells on the patch's border connect to the coarse free cells around it;
* ``P`` never holds a voxel on the box boundary, so every box-boundary cell is coarse and
  a component reaching it is unbounded (any box is sound for CAGED).

A continuous motion of the reference point inside free space passes through a chain of
free cells, consecutive ones touching; if the start cell's linked component holds no
boundary cell, no motion leaves the hand.  The patch is chosen by a heuristic (it only
decides whether the proof succeeds, never its soundness): the free *crease* voxels — all
eight corners within ``r`` of some piece, but not all of the same piece, so the union of
the pieces' balls covers the corners although no single ball does (where a passage
narrower than ``2r`` is left open by the coarse test) — grown by one voxel among the free
voxels whose centre is within ``r + h·√3/2`` of the hand (farther voxels hold no point
within ``r`` of the hand, so sub-dividing them blocks nothing).

The test runs at the query's voxel size on the ball test's box, after the coarse ball
test and before any orientation is evaluated; a cheap gate skips it when even the limit of
the refinement (every voxel whose *centre* is within ``r`` of the hand marked blocked) leaves
the start's component open, and it is skipped when its predicted cost (the coarse test's
time × ``m²``) does not fit the budget left.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time

import numpy as np

from .ball_distance import _piece_description
from .cobstacle import VoxelGrid
from .connectivity import summarize
from .geometry import HandGeometry, point_piece_distance

#: sub-divisions per axis tried by certified mode, in order
REFINE_FACTORS = (4,)

#: radius reduction (m) absorbing rounding in the corner-distance comparisons
_ROUNDING = 1e-9


@dataclass
class RefinedBall:
    """Outcome of one refined inscribed-ball attempt."""

    proved: bool
    note: str
    factor: int
    patch_voxels: int
    volume: float = 0.0
    components: int = 0
    caged_centres: np.ndarray | None = None  # on a proof: the confining cells' centres


def _lattice_box(origin, step, shape, lo, hi, cell_offset=0.5):
    """
    Return the index range of lattice points that may lie in ``[lo, hi]``.

    Index range ``[a, b)`` of lattice points ``origin + (i + cell_offset)·step`` (i <
    shape) that may lie in ``[lo, hi]`` (one point of slack each side).
    """
    o = np.asarray(origin)
    shape = np.asarray(shape)
    a = np.clip(np.floor((lo - o) / step - cell_offset).astype(int) - 1, 0, shape)
    b = np.clip(np.ceil((hi - o) / step - cell_offset).astype(int) + 2, 0, shape)
    return a, b


def choose_patch(hand: HandGeometry, grid: VoxelGrid, free: np.ndarray,
                 radius: float) -> np.ndarray:
    """
    Return the coarse voxels to sub-divide (a heuristic, see the module docstring).

    The free *crease* voxels — every corner within ``radius`` of some hand piece, but not all of
    them of the same piece (the coarse test leaves them free although the union of the pieces'
    balls covers their corners; finer cells can each fall inside one ball) — and the free voxels
    around them whose centre is within ``radius + h·√3/2`` of the hand.
    """
    from scipy.ndimage import binary_dilation

    h = grid.voxel_size
    eps = h * math.sqrt(3.0) / 2.0
    o = np.asarray(grid.origin)
    shape = np.asarray(grid.shape)
    in_union = np.zeros(tuple(shape + 1), dtype=bool)  # corner lattice
    near = np.zeros(grid.shape, dtype=bool)
    r = radius - _ROUNDING
    if hand.pieces:  # the pieces: compiled distances (geometry.PieceSet), all at once
        from .geometry import piece_set

        ps = piece_set(hand)
        corner_grid = VoxelGrid(tuple(float(v) for v in o - h / 2), h,
                                tuple(int(v) for v in shape + 1))
        ps.raster(corner_grid, r, r, 1, in_union)  # its voxel centres are grid's corners
        ps.raster(grid, r + eps, r + eps, 1, near)
    for sph in hand.spheres:
        lo, hi = sph[:3] - sph[3], sph[:3] + sph[3]
        a, b = _lattice_box(o, h, shape + 1, lo - r - eps, hi + r + eps, cell_offset=0.0)
        if np.any(b <= a):
            continue
        corners = [o[k] + np.arange(a[k], b[k]) * h for k in range(3)]
        centres = [o[k] + (np.arange(a[k], b[k]) + 0.5) * h for k in range(3)]

        def test(xs, ys, zs, rr, c=sph[:3], rad=sph[3]):
            d2 = ((xs - c[0]) ** 2)[:, None, None] + ((ys - c[1]) ** 2)[None, :, None] \
                + ((zs - c[2]) ** 2)[None, None, :]
            return d2 <= (rad + rr) ** 2
        in_union[a[0]:b[0], a[1]:b[1], a[2]:b[2]] |= test(*corners, r)
        bb = np.minimum(b, shape)
        near[a[0]:bb[0], a[1]:bb[1], a[2]:bb[2]] |= test(*[c_[:bb[k] - a[k]] for k, c_ in
                                                           enumerate(centres)], r + eps)
    c = in_union
    crease = (c[:-1, :-1, :-1] & c[1:, :-1, :-1] & c[:-1, 1:, :-1] & c[:-1, :-1, 1:]
              & c[1:, 1:, :-1] & c[1:, :-1, 1:] & c[:-1, 1:, 1:] & c[1:, 1:, 1:]) & free
    patch = binary_dilation(crease, structure=np.ones((3, 3, 3), bool)) & free & near
    patch[0] = patch[-1] = False
    patch[:, 0] = patch[:, -1] = False
    patch[:, :, 0] = patch[:, :, -1] = False
    return patch


def within_piece(points: np.ndarray, piece, radius: float) -> np.ndarray:
    """
    ``d(p, piece) <= radius`` for each point (P, 3), exact up to rounding.

    Solids: a point violating no facet (unit normals, from the vertices' hull) is inside; one
    whose largest violation exceeds ``radius`` is farther (the distance is at least every
    violation); one whose projection ``q`` on its most violated facet's plane lies in the
    piece is within that violation (``q`` is a point of the piece); the rest get the exact
    distance to the boundary triangles.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(piece.vertices) <= 2 or len(piece.face_normals) <= 2:
        return point_piece_distance(pts, piece) <= radius
    normals, offsets, _, _ = _piece_description(piece)
    viol = pts @ normals.T - offsets
    k = np.argmax(viol, axis=1)
    vmax = viol[np.arange(len(pts)), k]
    out = vmax <= 0.0
    mid = np.flatnonzero((vmax > 0.0) & (vmax <= radius))
    if len(mid):
        q = pts[mid] - vmax[mid, None] * normals[k[mid]]
        ok = np.all(q @ normals.T <= offsets - 1e-12, axis=1)
        out[mid[ok]] = True
        rest = mid[~ok]
        if len(rest):
            out[rest] = point_piece_distance(pts[rest], piece) <= radius
    return out


def fine_ball_blocked(hand: HandGeometry, radius: float, grid: VoxelGrid, patch: np.ndarray,
                      factor: int, lo_idx, hi_idx) -> np.ndarray:
    """
    Return the fine cells (edge ``h/m``) of the coarse box ``grid[lo_idx:hi_idx]``.

    Blocked where all eight corners of the fine cell lie within ``radius`` of one hand piece or
    sphere, tested only inside ``patch`` voxels (False elsewhere). Shape ``(hi − lo)·m``.

    Corners are the fine lattice points, tested exactly per piece
    (:func:`cage_ros.engine.ball_distance.within_distance`) on the part of the lattice that a piece
    can reach; a sub-voxel is blocked when its corners are all in one piece's set (that set is
    convex, so the whole sub-voxel is in it).
    """
    m = int(factor)
    r = radius - _ROUNDING
    lo_idx, hi_idx = np.asarray(lo_idx), np.asarray(hi_idx)
    fshape = (hi_idx - lo_idx) * m
    out = np.zeros(tuple(fshape), dtype=bool)
    if r <= 0:
        return out
    h = grid.voxel_size
    hf = h / m
    eps = h * math.sqrt(3.0) / 2.0
    forigin = np.asarray(grid.origin) + lo_idx * h
    pv = np.argwhere(patch[lo_idx[0]:hi_idx[0], lo_idx[1]:hi_idx[1], lo_idx[2]:hi_idx[2]])
    centres = forigin + (pv + 0.5) * h
    sub = np.arange(m + 1) * hf
    corner_off = np.stack(np.meshgrid(sub, sub, sub, indexing='ij'), axis=-1).reshape(-1, 3)
    cells = np.stack(np.meshgrid(*(np.arange(m),) * 3, indexing='ij'), axis=-1).reshape(-1, 3)

    def corners_full(inside):
        c = inside
        return (c[:, :-1, :-1, :-1] & c[:, 1:, :-1, :-1] & c[:, :-1, 1:, :-1] & c[:, :-1, :-1, 1:]
                & c[:, 1:, 1:, :-1] & c[:, 1:, :-1, 1:] & c[:, :-1, 1:, 1:] & c[:, 1:, 1:, 1:])

    def write(sel, full):
        idx = (pv[sel][:, None, :] * m + cells[None]).reshape(-1, 3)
        out[idx[:, 0], idx[:, 1], idx[:, 2]] |= full.reshape(-1)

    for piece in hand.pieces:
        lo, hi = piece.vertices.min(axis=0) - r - eps, piece.vertices.max(axis=0) + r + eps
        box = np.all((centres >= lo) & (centres <= hi), axis=1)
        if not box.any():
            continue
        sel = np.zeros(len(pv), dtype=bool)
        sel[box] = within_piece(centres[box], piece, r + eps)
        if not sel.any():
            continue
        # exact tests at the corners (the set within r of a convex piece is convex)
        pts = (forigin + pv[sel] * h)[:, None, :] + corner_off[None]
        inside = within_piece(pts.reshape(-1, 3), piece, r)
        write(sel, corners_full(inside.reshape(-1, m + 1, m + 1, m + 1)))
    for sph in hand.spheres:
        sel = np.linalg.norm(centres - sph[:3], axis=1) <= sph[3] + r + eps
        if sel.any():
            pts = (forigin + pv[sel] * h)[:, None, :] + corner_off[None]
            inside = np.linalg.norm(pts.reshape(-1, 3) - sph[:3], axis=1) <= sph[3] + r
            write(sel, corners_full(inside.reshape(-1, m + 1, m + 1, m + 1)))
    fine_patch = np.repeat(np.repeat(np.repeat(
        patch[lo_idx[0]:hi_idx[0], lo_idx[1]:hi_idx[1], lo_idx[2]:hi_idx[2]], m, 0), m, 1), m, 2)
    return out & fine_patch


def mixed_components(blocked: np.ndarray, patch: np.ndarray, factor: int, fine_blocked,
                     lo_idx, hi_idx):
    """
    Components of the mixed tiling.

    Coarse cells outside ``patch``, ``factor³`` fine cells inside it (see the module docstring).

    Inside the coarse box ``[lo_idx, hi_idx)`` (which holds the patch and a ring of one
    coarse voxel around it) everything is labelled on the fine lattice: patch voxels by
    ``fine_blocked``, the others up-sampled (a coarse cell is the union of its sub-cubes, so
    fine 26-adjacency is exactly "the closed cells touch").  Outside, the coarse labels of
    ``summarize(blocked | patch)``.  Both labellings are joined through every coarse free
    voxel of the box outside the patch (the same cell in both).  Returns ``(coarse summary,
    fine labels, root of each fine label, root of each coarse bounded label, root of
    infinity)``.
    """
    import cc3d
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = int(factor)
    coarse = summarize(blocked | patch)
    sl = tuple(slice(int(lo_idx[k]), int(hi_idx[k])) for k in range(3))
    sub_blocked = blocked[sl] & ~patch[sl]
    up = np.repeat(np.repeat(np.repeat(sub_blocked, m, 0), m, 1), m, 2)
    fine_free = ~(up | fine_blocked)
    labels, n_lab = cc3d.connected_components(fine_free, connectivity=26, return_N=True)
    n_c = coarse.n_bounded
    # nodes: 0 infinity, 1..n_c coarse bounded labels, n_c+1.. fine labels 1..n_lab
    ring = ~blocked[sl] & ~patch[sl]
    ci = np.argwhere(ring)
    flat = np.ravel_multi_index((ci + np.asarray(lo_idx)).T, blocked.shape)
    clab = coarse.label_at(flat)
    flab = labels[ci[:, 0] * m, ci[:, 1] * m, ci[:, 2] * m].astype(np.int64)
    rows = np.where(clab < 0, 0, 1 + clab)
    cols = n_c + flab
    n = 1 + n_c + n_lab
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    fine_root = np.concatenate([[-1], comp[n_c + 1:]])
    return coarse, labels, fine_root, comp[1:1 + n_c], int(comp[0])


def may_close(hand: HandGeometry, radius: float, grid: VoxelGrid, blocked: np.ndarray,
              start) -> bool:
    """
    Whether refinement can plausibly close the leak (a heuristic gate, never a proof).

    Also marking every voxel whose *centre* is within ``radius`` of the hand (what the ball test
    tends to as the voxels shrink) must enclose the start.
    """
    h = grid.voxel_size
    o = np.asarray(grid.origin)
    shape = np.asarray(grid.shape)
    mask = blocked.copy()
    if hand.pieces:  # voxel centres within radius of a piece (compiled distances)
        from .geometry import piece_set

        piece_set(hand).raster(grid, radius, radius, 1, mask)
    for sph in hand.spheres:
        a, b = _lattice_box(o, h, shape, sph[:3] - sph[3] - radius, sph[:3] + sph[3] + radius)
        if np.any(b <= a):
            continue
        axes = [o[k] + (np.arange(a[k], b[k]) + 0.5) * h - sph[k] for k in range(3)]
        d2 = (
            (axes[0] ** 2)[:, None, None]
            + (axes[1] ** 2)[None, :, None]
            + (axes[2] ** 2)[None, None, :]
        )
        mask[a[0]:b[0], a[1]:b[1], a[2]:b[2]] |= d2 <= (sph[3] + radius) ** 2
    mask[tuple(start)] = False
    s = summarize(mask)
    return int(s.label_at(np.array([np.ravel_multi_index(tuple(start), grid.shape)]))[0]) >= 0


def refined_ball_proof(hand: HandGeometry, radius: float, grid: VoxelGrid, blocked: np.ndarray,
                       x0, factor: int, deadline: float | None = None,
                       max_fine_cells: int = 24_000_000) -> RefinedBall:
    """
    Prove CAGED by the inscribed ball with a patch of voxels sub-divided.

    CAGED by the inscribed ball with a patch of ``grid``'s voxels sub-divided ``factor``
    times per axis (see the module docstring).  ``blocked`` is the coarse ball test on
    ``grid`` (:func:`cage_ros.engine.certify.ball_blocked`).
    """
    h = grid.voxel_size
    m = int(factor)
    start = grid.index_of(x0)
    if start is None:
        return RefinedBall(False, "the start is outside the ball test's box", m, 0)
    if blocked[start]:
        return RefinedBall(False, 'start cell blocked (inconsistent: the start pose is free)', m,
                           0)
    if not may_close(hand, radius, grid, blocked, start):
        return RefinedBall(False, 'the passage is wider than the inscribed ball even at the '
                           'finest voxels (voxel centres within the inscribed radius of the '
                           'hand leave it open)', m, 0)
    patch = choose_patch(hand, grid, ~blocked, radius)
    count = int(patch.sum())
    if count == 0:
        return RefinedBall(False, 'no voxel near a passage to refine', m, 0)
    idx = np.argwhere(patch)
    lo_idx = np.maximum(idx.min(axis=0) - 1, 0)
    hi_idx = np.minimum(idx.max(axis=0) + 2, np.asarray(grid.shape))
    if int(np.prod(hi_idx - lo_idx)) * m ** 3 > max_fine_cells:
        return RefinedBall(False, f'the box of {count} passage voxels is too large at 1/{m}',
                           m, count)
    if deadline is not None and time.perf_counter() > deadline:
        return RefinedBall(False, 'time budget spent', m, count)
    fine = fine_ball_blocked(hand, radius, grid, patch, m, lo_idx, hi_idx)
    coarse, labels, fine_root, coarse_root, inf_root = mixed_components(
        blocked, patch, m, fine, lo_idx, hi_idx)
    hf = h / m
    p = np.floor((np.asarray(x0, float) - np.asarray(grid.origin)) / hf).astype(int) - lo_idx * m
    if np.all(p >= 0) and np.all(p < np.asarray(labels.shape)):
        lab = int(labels[tuple(p)])
        if lab == 0:
            return RefinedBall(False, 'start cell blocked (inconsistent: the start pose is free)',
                               m, count)
        root = int(fine_root[lab])
    else:
        lab = int(coarse.label_at(np.array([np.ravel_multi_index(start, grid.shape)]))[0])
        root = inf_root if lab < 0 else int(coarse_root[lab])
    components = len(np.unique(np.concatenate([coarse_root, fine_root[1:], [inf_root]])))
    if root == inf_root:
        return RefinedBall(False, f'the reference point can reach the boundary ({count} voxels '
                           f'near passages refined to {hf:g} m)', m, count, components=components)
    # the confining cells: fine cells in the box, coarse bounded voxels outside it
    fsel = (fine_root[labels] == root) & (labels > 0)
    n_fine = int(np.count_nonzero(fsel))
    fsel = fsel.reshape(fsel.shape[0] // m, m, fsel.shape[1] // m, m, fsel.shape[2] // m, m)
    cin = np.argwhere(fsel.any(axis=(1, 3, 5))) + lo_idx  # coarse voxels holding them
    inside_box = np.zeros(grid.shape, dtype=bool)
    inside_box[lo_idx[0]:hi_idx[0], lo_idx[1]:hi_idx[1], lo_idx[2]:hi_idx[2]] = True
    cvox = coarse.bounded_index[coarse_root[coarse.bounded_label] == root]
    cvox = cvox[~inside_box.ravel()[cvox]]
    centres = grid.centre(np.concatenate([cin,
                                          np.stack(np.unravel_index(cvox, grid.shape), axis=1)]))
    volume = len(cvox) * h ** 3 + n_fine * hf ** 3
    return RefinedBall(True, f'reference point confined to {n_fine} cells of {hf:g} m and '
                       f'{len(cvox)} of {h:g} m ({count} voxels near passages refined)',
                       m, count, volume, components, centres)
