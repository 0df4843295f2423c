"""
Orientation-dependent CAGED proof for a box: the *window layer* (issue 12, item 4).

The inscribed-ball test (:func:`cage_ros.engine.certify.ball_blocked`) ignores orientation:
a brick that cannot *turn* to pass between two fingers still has a ball-free way out for
its reference point.  This proof adds the orientation where it matters, at the narrowest
place of that way out, and nowhere else.

The argument (every step an over-approximation of what the object can do)
--------------------------------------------------------------------------
1. *Where the reference point can be*: a pose whose reference point lies in a voxel the
   ball test blocked (a closed cube every point of which puts a hand point inside the
   object's inscribed ball) collides.  So a free motion keeps its reference point in the
   free voxels, in the 26-connected component ``B`` of the start voxel.
2. *A layer every escape crosses*: breadth-first layers of ``B`` from the start voxel
   (26-adjacency).  A continuous motion visits a chain of 26-adjacent closed voxels, whose
   layer numbers change by at most one per step, and an escape reaches the ball grid's
   boundary (the grid holds the hand's bounding box); so it visits every layer below the
   first one that touches the boundary.  The smallest such layer past the start's own
   pocket is taken (the windows between fingers): :func:`window_layer`.
3. *Every configuration there collides*: for each voxel of the layer and each cell of
   orientations, a sound test shows that every pose of the cell overlaps the hand.  Then
   no escape exists: CAGED.

   * Cells: the object's symmetry-reduced 4608 grid with its rigorous covering radius
     ``θ`` (a pose near a member ``q·g`` of the effective sample set occupies what the
     pose near ``q`` occupies: ``g`` maps the box to itself), each cell ``R_c·exp(ω)``,
     ``|ω| <= θ``.  An unproven cell is split: the root ball into ``4³`` ω-cubes, a cube
     into 8 (a cube of half-width ``w`` around ``ω_i`` lies within ``w·√3`` of
     ``R_c·exp(ω_i)``: the exponential map does not lengthen, ``d(e^a, e^b) <= |a − b|``),
     or its voxel into 8 when the voxel's half-diagonal outweighs what the next rotation
     split would leave.  Cubes that miss the root ball are dropped.
   * Within a cell (reference point within ``δ`` of the voxel centre ``c``, rotation within
     ``r`` of ``R``), a hand point ``p`` has object-frame position ``a'`` with
     ``|a' − a| <= δ + β|a|``, ``β = 2 sin(r/2)``, ``a = Rᵀ(p − c)``.
   * Tests, on the hand as segments (the segment pieces and the edges of the other pieces:
     points of the hand, so leaving the rest out only proves less):
     *deep point* — a segment end with ``|a_k| + δ + β|a| <= e_k`` on every axis;
     *pierce* — a segment crosses a plane inside the box robustly: with ``A = δ + β|x₀|``
     at the nominal crossing ``x₀``, the moved segment still crosses that plane within
     ``A(cos φ + sin φ)/(sin φ − β)`` of ``x₀`` (``φ`` the angle to the plane; the plane
     across the segment: within ``A/(1 − β)``), inside the box's section, if the segment
     extends ``A/(sin φ − β)`` beyond ``x₀`` both ways;
     *wedge* — two chord points inside the box near opposite faces of one axis (margins
     ``m₁, m₂``), robust along the other axes: the difference of two hand points'
     object-frame positions does not depend on the translation and turns by at most
     ``β|p₁ − p₂|``, so both can leave only if ``m₁ + m₂ < β|p₁ − p₂|`` — the object
     squeezed between two fingers.
   The tests are compiled (``_kernels.layer_refine``, one thread per share of the layer's
   voxels); :func:`blocked_cells` is the same arithmetic in numpy, the reference the tests
   compare with (there is no numpy driver: without the compiled kernel the proof is not
   attempted).

What it does not do: objects other than boxes; a layer that is not fully blocked (the
cells that escape through it would need the cell graph across layers) is "not proved".
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import math

import numpy as np

from . import orientations
from .cache import Cache, identity
from .cobstacle import VoxelGrid
from .geometry import HandGeometry
from .objects import ObjectShape
from .parallel import worker_count
from .rotations import quat_to_matrix

try:  # built by `pip install -e .` / colcon from _kernels.c
    from . import _kernels as _compiled
except ImportError:  # pragma: no cover - the proof is then not attempted
    _compiled = None

#: the orientation grid whose symmetry-reduced cells are the roots
ROOT_ORIENTATIONS = 4608
#: the root ball is split into ROOT_SPLIT³ ω-cubes (a split into 2³ would barely shrink it)
ROOT_SPLIT = 4
#: root cells hold ROOT_BLOCK³ voxels of the layer's grid (their first voxel split gives
#: the layer's own voxels, and only those are kept); 2 measured 15–20 % faster than 1
ROOT_BLOCK = 2
#: at most this many splits below a root cell; a finest cell unproven ends the proof
MAX_DEPTH = 8
#: a voxel is split instead of the rotation cell when its half-diagonal exceeds β·ρ for the
#: next rotation split, ρ = RHO_SHARE·|e| (measured on the family's caged bricks)
RHO_SHARE = 3.0
#: a layer is only looked for when the first boundary layer is at least this far out
MIN_LAYERS = 3

_SEGMENTS = Cache(max_items=16)


@dataclass(frozen=True)
class LayerProof:
    """
    Outcome of :func:`layer_proof`.

    ``proved``: every pose with its reference point in the layer overlaps the hand.
    ``layer``: the layer's index (``-1``: none found); ``layer_voxels`` (V, 3) its voxel indices;
    ``inside``: centres (K, 3) of the voxels of ``B`` below the layer (where the reference
    point stays, on a proof); ``counts``: (levels, 2) cells tested / unproven per level;
    ``status``: 1 proved, 0 a finest cell unproven, -1 the deadline, -3 not attempted.
    """

    proved: bool
    note: str
    layer: int = -1
    layer_voxels: np.ndarray | None = None
    inside: np.ndarray | None = None
    counts: np.ndarray | None = None
    status: int = -3


def hand_segments(hand: HandGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    ``(P, U, L)``.

    Start points (M, 3), unit directions (M, 3) and lengths (M,) of the hand's segments: its
    two-vertex pieces and the edges of its other pieces (points of the hand; spheres are left out,
    which only proves less). Cached per hand.
    """
    key = identity(hand)
    hit = _SEGMENTS.get(key)
    if hit is not None:
        return hit
    from .ball_distance import _piece_description

    P, Q = [], []
    for piece in hand.pieces:
        v = np.asarray(piece.vertices, float)
        if len(v) == 2:
            P.append(v[0])
            Q.append(v[1])
        elif len(v) > 2:
            edges = _piece_description(piece)[3]
            P.extend(edges[:, 0])
            Q.extend(edges[:, 1])
    P = np.asarray(P, float).reshape(-1, 3)
    Q = np.asarray(Q, float).reshape(-1, 3)
    L = np.linalg.norm(Q - P, axis=1)
    keep = L > 1e-12
    out = (np.ascontiguousarray(P[keep]),
           np.ascontiguousarray((Q[keep] - P[keep]) / L[keep, None]),
           np.ascontiguousarray(L[keep]))
    _SEGMENTS.put(key, out)
    return out


def bfs_layers(region: np.ndarray, start,
               stop_at_boundary: bool = False) -> tuple[np.ndarray, int]:
    """
    Breadth-first layer of every voxel of ``region`` (bool, 3-D) from ``start`` under 26-adjacency.

    ``(layers (int32; -1 outside the region or not reached), the first layer with a voxel on the
    grid's boundary (-1: none))``. With ``stop_at_boundary`` the search ends with that layer (later
    voxels stay -1).
    """
    shape = np.asarray(region.shape)
    padded = np.zeros(tuple(shape + 2), bool)
    padded[1:-1, 1:-1, 1:-1] = region
    pshape = padded.shape
    edge = np.zeros(pshape, bool)  # the region's voxels on the grid's boundary
    edge[1:-1, 1:-1, 1:-1] = True
    edge[2:-2, 2:-2, 2:-2] = False
    edge = edge.ravel()
    strides = np.array([pshape[1] * pshape[2], pshape[2], 1])
    offs = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                     if (a, b, c) != (0, 0, 0)]) @ strides
    dist = np.full(padded.size, -1, np.int32)
    todo = padded.ravel().copy()  # in the region and not yet reached
    mark = np.zeros(padded.size, bool)
    s = int(np.dot(np.asarray(start) + 1, strides))
    touch = -1
    if not todo[s]:
        return dist.reshape(pshape)[1:-1, 1:-1, 1:-1].copy(), touch
    front = np.array([s])
    todo[s] = False
    dist[s] = 0
    layer = 0
    if edge[s]:
        touch = 0
    while len(front) and not (stop_at_boundary and touch >= 0):
        layer += 1
        nb = (front[:, None] + offs[None, :]).ravel()
        nb = nb[todo[nb]]  # the padding is never in the region
        todo[nb] = False
        mark[nb] = True  # each voxel once, in index order
        nb = np.flatnonzero(mark)
        mark[nb] = False
        dist[nb] = layer
        front = nb
        if touch < 0 and edge[nb].any():
            touch = layer
    return dist.reshape(pshape)[1:-1, 1:-1, 1:-1].copy(), touch


def window_layer(free: np.ndarray, start) -> tuple[np.ndarray, int, list[int]] | None:
    """
    Step 2 of the argument.

    ``(layer numbers of B up to the first boundary layer, the layer j, the layer sizes)``, or
    ``None`` when the start's component does not reach the boundary (the ball test proves that
    case) or has no layer narrower than its pocket before the boundary.
    """
    dist, touch = bfs_layers(free, start, stop_at_boundary=True)
    if touch < MIN_LAYERS:  # also -1: enclosed
        return None
    sizes = np.bincount(dist[dist >= 0].ravel()).tolist()
    peak = int(np.argmax(sizes[:touch]))
    if peak >= touch - 1:
        return None
    j = max(1, peak + int(np.argmin(sizes[peak:touch - 1])))
    return dist, j, sizes


def blocked_cells(C, R, beta, delta, P, U, L, e, eps=1e-9) -> np.ndarray:
    """
    Numpy reference of the compiled cell test.

    For cells (voxel centre ``C[k]``, nominal rotation ``R[k]`` (3, 3), ``beta[k]``, reference
    point within ``delta`` of the centre), True where a test proves that every pose of the cell
    overlaps a hand segment ``(P, U, L)``; box half extents ``e``. Cells with ``beta >= 1`` are
    never claimed.
    """
    C, R, beta = np.asarray(C, float), np.asarray(R, float), np.asarray(beta, float)
    K = len(C)
    if np.any(beta >= 1):  # r >= 60°: the pierce reach A / (1 − β) is no bound; claim nothing
        out = np.zeros(K, bool)
        small = beta < 1
        if small.any():
            out[small] = blocked_cells(C[small], R[small], beta[small], delta, P, U, L, e, eps)
        return out
    Pp = np.einsum('kmj,kji->kmi', P[None] - C[:, None], R)  # R^T (p - c)
    Up = np.einsum('mj,kji->kmi', U, R)
    out = np.zeros(K, bool)
    for pts in (Pp, Pp + L[None, :, None] * Up):  # deep points: the segment ends
        A = delta + beta[:, None] * np.linalg.norm(pts, axis=2)
        out |= np.any(np.all(np.abs(pts) + A[..., None] <= e - eps, axis=2), axis=1)
    s_in = np.zeros(Pp.shape[:2])
    s_out = np.broadcast_to(L, Pp.shape[:2]).copy()
    for k in range(3):  # the chord of each segment in the box (nominal pose)
        u = Up[..., k]
        with np.errstate(divide='ignore', invalid='ignore'):
            t1 = (-e[k] - Pp[..., k]) / u
            t2 = (e[k] - Pp[..., k]) / u
        par = np.abs(u) < 1e-12
        inside = np.abs(Pp[..., k]) < e[k]
        s_in = np.maximum(s_in,
                          np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)))
        s_out = np.minimum(s_out,
                           np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)))
    has = s_in < s_out
    # wedge: two chord points near opposite faces of one axis
    fr = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    with np.errstate(invalid='ignore'):
        sp = s_in[..., None] + fr * (s_out - s_in)[..., None]
    pts = (Pp[:, :, None, :] + sp[..., None] * Up[:, :, None, :]).reshape(K, -1, 3)
    valid = np.repeat(has, len(fr), axis=1)
    need = delta + beta[:, None] * np.linalg.norm(pts, axis=2)
    marg = e - np.abs(pts)
    ar = np.arange(K)
    for k in range(3):
        lat = valid.copy()
        for j in range(3):
            if j != k:
                lat &= marg[..., j] >= need + eps
        below, above = pts[..., k] + e[k], e[k] - pts[..., k]
        c1 = lat & (above > need + eps) & (below > 0)
        c2 = lat & (below > need + eps) & (above > 0)
        i1 = np.argmax(np.where(c1, below, -np.inf), axis=1)
        i2 = np.argmax(np.where(c2, above, -np.inf), axis=1)
        d12 = np.linalg.norm(pts[ar, i1] - pts[ar, i2], axis=1)
        out |= c1[ar, i1] & c2[ar, i2] & (below[ar, i1] + above[ar, i2] > beta * d12 + eps)
    ki, mi = np.nonzero(has & ~out[:, None])
    if len(ki) == 0:
        return out
    b = beta[ki]
    ok = np.zeros(len(ki), bool)
    for frac in (0.5, 0.25, 0.75):  # pierce, at three crossing points of the chord
        s0 = s_in[ki, mi] + frac * (s_out[ki, mi] - s_in[ki, mi])
        u = Up[ki, mi]
        x0 = Pp[ki, mi] + s0[:, None] * u
        A = delta + b * np.linalg.norm(x0, axis=1)
        S = A / (1 - b)  # the plane across the segment (φ = 90°)
        good = (s0 - S >= 0) & (s0 + S <= L[mi])
        for k in range(3):
            good &= np.abs(x0[:, k]) + S * np.sqrt(np.maximum(0, 1 - u[:, k] ** 2)) <= e[k] - eps
        ok |= good
        for k in range(3):  # the planes parallel to the box's faces
            sphi = np.abs(u[:, k])
            cphi = np.sqrt(np.maximum(0, 1 - sphi ** 2))
            with np.errstate(divide='ignore', invalid='ignore'):
                S = A / (sphi - b)
                r = A * (cphi + sphi) / (sphi - b)
            good = (sphi > b) & (s0 - S >= 0) & (s0 + S <= L[mi]) & (np.abs(x0[:, k]) < e[k] - eps)
            for j in range(3):
                if j != k:
                    good &= np.abs(x0[:, j]) + r <= e[j] - eps
            ok |= good
    np.logical_or.at(out, ki[ok], True)
    return out


def compiled_cells(C, R, beta, delta, P, U, L, e) -> np.ndarray:
    """:func:`blocked_cells` compiled (``_kernels.layer_cells``)."""
    C = np.ascontiguousarray(C, float)
    out = np.zeros(len(C), np.uint8)
    _compiled.layer_cells(P, U, L, np.ascontiguousarray(e, float), C,
                          np.ascontiguousarray(np.asarray(R, float).reshape(-1, 9)),
                          np.ascontiguousarray(beta, float), float(delta), out)
    return out.astype(bool)


def _root_voxels(grid: VoxelGrid, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """
    Return the root voxels holding the layer voxels ``idx`` (grid indices).

    ``(centres (V, 3), octant masks (V,) uint8, half-width)``: blocks of ROOT_BLOCK³ (2 or 1)
    voxels.
    """
    h = grid.voxel_size
    if ROOT_BLOCK == 1:
        return (np.ascontiguousarray(grid.centre(idx)), np.full(len(idx), 255, np.uint8), h / 2)
    if ROOT_BLOCK != 2:
        raise ValueError('ROOT_BLOCK must be 1 or 2')
    blocks, inverse = np.unique(idx // 2, axis=0, return_inverse=True)
    bits = ((idx[:, 0] & 1) | ((idx[:, 1] & 1) << 1) | ((idx[:, 2] & 1) << 2)).astype(np.uint8)
    masks = np.zeros(len(blocks), np.uint8)
    np.bitwise_or.at(masks, inverse.ravel(), (1 << bits).astype(np.uint8))
    centres = np.asarray(grid.origin) + (2 * blocks + 1) * h
    return np.ascontiguousarray(centres), masks, h


def layer_proof(hand: HandGeometry, obj: ObjectShape, x0, grid: VoxelGrid, blocked: np.ndarray,
                deadline: float, threads: int | None = None) -> LayerProof:
    """
    Return the window-layer proof (module docstring) for a box ``obj`` starting at ``x0``.

    On the ball test's ``grid`` and its ``blocked`` voxels; stops at ``deadline``
    (``time.perf_counter()``).
    """
    if obj.kind != 'box':
        return LayerProof(False, 'window layer: boxes only')
    if _compiled is None:
        return LayerProof(False, 'window layer: the compiled kernel is not built')
    start = grid.index_of(np.asarray(x0, float))
    free = ~blocked
    if not free[start]:
        return LayerProof(False, 'window layer: the start voxel is blocked')
    found = window_layer(free, start)
    if found is None:
        return LayerProof(False, 'window layer: no narrow layer before the boundary')
    dist, j, sizes = found
    layer_idx = np.argwhere(dist == j)
    C, masks, hv = _root_voxels(grid, layer_idx)
    P, U, L = hand_segments(hand)
    e = np.asarray(obj.dimensions, float) / 2
    red = orientations.reduce(orientations.grid(ROOT_ORIENTATIONS), obj.symmetry)
    bases = np.ascontiguousarray(quat_to_matrix(red.quaternions).reshape(-1, 9))
    theta = float(red.covering_radius)
    stop = np.zeros(1, np.uint8)
    n = max(1, min(threads or worker_count(), len(C)))
    counts = [np.zeros(2 * (MAX_DEPTH + 1), np.int64) for _ in range(n)]
    rho = RHO_SHARE * float(np.linalg.norm(e))

    def run(i):
        return _compiled.layer_refine(P, U, L, e, np.ascontiguousarray(C[i::n]), bases, theta, hv,
                                      ROOT_SPLIT, MAX_DEPTH, float(deadline), counts[i], stop, rho,
                                      np.ascontiguousarray(masks[i::n]))

    if n == 1:
        status = [run(0)]
    else:
        with ThreadPoolExecutor(n) as pool:
            status = list(pool.map(run, range(n)))
    total = np.sum(counts, axis=0).reshape(-1, 2)
    tested = int(total[:, 0].sum())
    where = (f'layer {j} of the ball-free region ({len(layer_idx)} voxels of {grid.voxel_size:g} '
             'm, '
             f'{len(red.quaternions)} root orientation cells of {math.degrees(theta):.1f} deg)')
    if all(s == 1 for s in status):
        inside = grid.centre(np.argwhere((dist >= 0) & (dist < j)))
        return LayerProof(True,
                          f'every pose with its reference point in {where} overlaps the hand '
                          f'({tested} cells tested)', j, layer_idx, inside, total, 1)
    if any(s == 0 for s in status):
        return LayerProof(False, f'window layer: a cell of the finest level in {where} is not '
                                 f'proved blocked ({tested} cells tested)', j, layer_idx, None,
                          total, 0)
    return LayerProof(False, f'window layer: time budget spent in {where} ({tested} cells tested)',
                      j, layer_idx, None, total, -1)
