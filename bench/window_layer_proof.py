"""
A prototype of a sound orientation-dependent CAGED proof (issue 12, item 4): the "window layer".

Research code, not used by the engine (numpy; minutes, not the 2 s target).

    .venv/bin/python bench/window_layer_proof.py                      # brick-oc-1, 0.5 mm
    .venv/bin/python bench/window_layer_proof.py --scene brick-oc-2 --voxel 0.0005 --splits 4,2,2

It prints, per level of orientation refinement, how many cells were tested and how many are
still unproven, and ends with CAGED (proved) or "not proved".  One run on brick-oc-1 (paper
hand closed to 1.15, box 14.5×16.5×20 mm), 0.5 mm, splits 4,2,2, niced next to other jobs:
408 layer voxels; levels 13.9° / 6.0° / 3.0° / 1.5°: 470 016 / 4 011 200 / 1 281 644 /
84 012 cells, 62 675 / 200 738 / 12 477 / 0 unproven: CAGED in 947 s.

The argument (every step an over-approximation of what the object can do)
--------------------------------------------------------------------------
1. *Where the reference point can be*: the inscribed-ball test's free voxels (an
   orientation-free over-approximation, ``certify.ball_blocked``), the 26-connected
   component of the start voxel: ``B``.
2. *A layer every escape crosses*: breadth-first layers of ``B`` from the start voxel
   (26-adjacency).  A continuous motion visits a chain of 26-adjacent closed voxels, whose
   layer numbers change by at most one per step, and an escape reaches the ball grid's
   boundary; so it visits every layer below the first one that touches the boundary.  The
   smallest such layer past the start's own pocket is taken (the windows between fingers).
3. *Every configuration there collides*: for each voxel of the layer (closed cube, centre
   ``c``, half-diagonal ``δ``) and each cell of orientations, a sound test shows that every
   pose of the cell overlaps the hand.  Then no escape exists.
   * Cells: the symmetry-reduced 4608 grid (rigorous covering radius θ; the box's symmetry
     gives the same occupancy), each cell ``R_c·exp(ω)``, ``|ω| <= θ``, refined as cubes of
     ω split ``m³`` ways; a cube of half-width ``w`` around ``ω_i`` lies within ``w·√3`` of
     ``R_c·exp(ω_i)`` (the exponential map does not lengthen: ``d(e^a, e^b) <= |a − b|``).
     Within a cell of radius ``r``, a hand point ``p`` has object-frame position
     ``a' = Rᵀ(p − t)`` with ``|a' − a| <= δ + β|a|``, ``β = 2 sin(r/2)``, ``a = R_iᵀ(p − c)``.
   * Tests (the hand's pieces as segments: the paper hand's links, polytope edges):
     *deep point* — a segment end with ``|a_k| + δ + β|a| <= e_k``;
     *pierce* — a segment crosses a plane inside the box robustly: with ``A = δ + β|x₀|``
     at the nominal crossing ``x₀``, the perturbed segment still crosses that plane within
     ``A(cos φ + sin φ)/(sin φ − β)`` of ``x₀`` (``φ`` the angle to the plane), inside the
     box's section, if the segment extends ``A/(sin φ − β)`` beyond ``x₀`` both ways;
     *wedge* — two hand points inside the box near opposite faces of one axis (margins
     ``m₁, m₂``), robust along the other axes: since translation moves both alike, both can
     leave only if ``m₁ + m₂ < β|p₁ − p₂|`` — the object squeezed between two fingers.  The
     wedge test is what proves the cells where each finger alone only grazes the object.
Not done: a compiled version and the engine's integration; a layer that is not fully blocked
would need the cell graph across three layers (cells linked when voxels touch and their
orientation balls meet), which this prototype does not build.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def hand_segments(hand):
    """
    (P, U, L).

    Start points, unit directions and lengths of the hand's segments (the segment pieces, and the
    edges of the polytope pieces, which lie in them).
    """
    from cage_ros.engine.ball_distance import _piece_description

    P, Q = [], []
    for piece in hand.pieces:
        v = piece.vertices
        if len(v) == 2:
            P.append(v[0])
            Q.append(v[1])
        elif len(v) > 2:
            for a, b in _piece_description(piece)[3]:
                P.append(a)
                Q.append(b)
    P, Q = np.array(P), np.array(Q)
    L = np.linalg.norm(Q - P, axis=1)
    keep = L > 1e-12
    return P[keep], (Q[keep] - P[keep]) / L[keep, None], L[keep]


def blocked_cells(C, R, beta, delta, P, U, L, e, eps=1e-9):
    """
    For cells (voxel centre ``C[k]``, nominal rotation ``R[k]``, ``beta[k]``).

    True where a test proves that every pose of the cell overlaps a hand segment; box half extents
    ``e``.
    """
    K = len(C)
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


def window_layer(hand, obj, x0, h):
    """``(voxel centres of the layer, its index, the layer sizes)`` (step 2 above)."""
    from cage_ros.engine.certify import ball_blocked, ball_grid
    import cc3d
    from scipy import ndimage

    g = ball_grid(hand, x0, h)
    free = ~ball_blocked(hand, obj.inradius, g)
    lab = cc3d.connected_components(free, connectivity=26)
    sv = g.index_of(x0)
    B = lab == lab[sv]
    dist = np.full(B.shape, -1, np.int32)
    front = np.zeros(B.shape, bool)
    front[sv] = True
    dist[sv] = 0
    sizes, touch = [1], None
    while front.any():
        front = ndimage.binary_dilation(front, np.ones((3, 3, 3), bool)) & B & (dist < 0)
        dist[front] = len(sizes)
        sizes.append(int(front.sum()))
        on_edge = any(front.take(i, axis=a).any() for a in range(3) for i in (0, -1))
        if on_edge and touch is None:
            touch = len(sizes) - 1
    if touch is None or touch < 3:
        return None, None, sizes
    peak = int(np.argmax(sizes[:touch]))
    if peak >= touch - 1:
        return None, None, sizes
    j = peak + int(np.argmin(sizes[peak:touch - 1]))
    return g.centre(np.argwhere(dist == j)), j, sizes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scene', default='brick-oc-1', help='a box scene of bench/general_family.py')
    ap.add_argument('--voxel', type=float, default=0.0005)
    ap.add_argument('--splits', default='4,2,2', help='ω-cube splits per refinement level')
    args = ap.parse_args(argv)
    from cage_ros.engine import orientations
    from cage_ros.engine.rotations import quat_to_matrix, rotvec_quat
    import general_family as gf

    scene = {s.id: s for s in gf.family()}[args.scene]
    hand, obj = scene.hand_geometry(), scene.object()
    if obj.kind != 'box':
        raise SystemExit('boxes only')
    x0, h, e = np.array(scene.position), args.voxel, np.array(obj.dimensions) / 2
    P, U, L = hand_segments(hand)
    t0 = time.perf_counter()
    C, j, sizes = window_layer(hand, obj, x0, h)
    if C is None:
        print(f'no layer found (layer sizes {sizes[:40]})')
        return 1
    print(f'{scene.id}: {obj.source}; layer {j} of the ball-free region: {len(C)} voxels of '
          f'{h * 1000:g} mm')
    red = orientations.reduce(orientations.grid(4608), obj.symmetry)
    theta, delta = red.covering_radius, h * math.sqrt(3) / 2
    cells_v = np.repeat(np.arange(len(C)), red.n)
    base = quat_to_matrix(red.quaternions)[np.tile(np.arange(red.n), len(C))]
    om, w, radius = np.zeros((len(cells_v), 3)), np.full(len(cells_v), theta), theta
    splits = [int(v) for v in args.splits.split(',') if v]
    for level in range(len(splits) + 1):
        rot = base @ quat_to_matrix(rotvec_quat(om)) if level else base
        beta = np.full(len(cells_v), 2 * math.sin(min(radius, math.pi) / 2))
        blk = np.zeros(len(cells_v), bool)
        for a in range(0, len(cells_v), 20000):
            sl = slice(a, a + 20000)
            blk[sl] = blocked_cells(C[cells_v[sl]], rot[sl], beta[sl], delta, P, U, L, e)
        todo = ~blk
        print(f'level {level}: cells of radius {math.degrees(radius):.2f}°: {len(cells_v)} '
              'tested, '
              f'{int(todo.sum())} unproven ({time.perf_counter() - t0:.1f} s)', flush=True)
        if not todo.any():
            print(f'CAGED: every pose with its reference point in layer {j} overlaps the hand '
                  f'({time.perf_counter() - t0:.1f} s)')
            return 0
        if level == len(splits):
            break
        m = splits[level]
        cells_v, base, om, w = cells_v[todo], base[todo], om[todo], w[todo]
        offs = (np.arange(m) + 0.5) / m * 2 - 1
        sub = np.stack(np.meshgrid(offs, offs, offs, indexing='ij'), -1).reshape(-1, 3)
        cells_v = np.repeat(cells_v, len(sub))
        base = np.repeat(base, len(sub), axis=0)
        om = np.repeat(om, len(sub), axis=0) + np.tile(sub,
                                                       (len(w),
                                                        1)) * np.repeat(w, len(sub))[:, None]
        w = np.repeat(w / m, len(sub))
        radius = float(w[0] * math.sqrt(3))
        keep = np.linalg.norm(om,
                              axis=1) - w * math.sqrt(3) <= theta  # cubes that meet the root ball
        cells_v, base, om, w = cells_v[keep], base[keep], om[keep], w[keep]
    print(f'not proved: {int(todo.sum())} cells unproven ({time.perf_counter() - t0:.1f} s)')
    return 1


if __name__ == '__main__':
    sys.exit(main())
