"""
Test the window-layer CAGED proof the way a sceptical reviewer would.

The proof is cage_ros.engine.layer_proof and its compiled kernels ``_kernels.layer_cells`` /
``layer_refine``.

A CAGED certificate is a proof, so most of this file checks the proof's steps from outside:

* the compiled cell test equals its numpy reference (``blocked_cells``) on random cells, with
  both outcomes frequent;
* an independent soundness oracle: for cells the compiled test declares blocked, poses are
  drawn inside the cell (reference point in the ball of radius ``delta`` about the centre,
  rotation ``R·exp(ω)`` with ``|ω| <= r``, ``beta = 2 sin(r/2)``), uniformly and on the
  balls' surfaces, then pushed towards the least overlap by a random hill-climb; every pose
  must put a hand segment inside the open box (the oracle's own exact Liang–Barsky clipping,
  plus an exact depth function that steers the climb).  The hard cells are chosen on
  purpose: cells proved at the coarsest radius, cells just at the border (proved at r with
  the parent-size cell unproven), cells proved at r but not at 1.3·r.  The refinement
  (``layer_refine``) is attacked end to end the same way on whole root cells (voxel cube ×
  ball of θ about a root orientation), also with voxel splits forced.  The other way round:
  free poses (by the oracle, and the poses of certified escape paths) must never lie in a
  cell claimed blocked.  Planted violations show the oracle bites;
* the breadth-first layers against a plain deque BFS; the layer is a cut of the ball-free
  region (checked with a dilation, not with the module's own code);
* no proof where an escape exists (cubes below the critical gap, a shrunk brick with a
  certified and independently re-checked escape path);
* the end-to-end CAGED certificate on brick-oc-1 and the counts' bookkeeping;
* edges: a passed deadline, non-box objects, a blocked start, malformed kernel arguments.
"""

import collections
import itertools
import math
from pathlib import Path
import sys
import time

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial.transform import Rotation, Slerp

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'bench'))

from cage_ros.engine import certify, objects, orientations  # noqa: E402, I100
from cage_ros.engine import layer_proof as lp  # noqa: E402
from cage_ros.engine.cobstacle import point_in_collision  # noqa: E402
from cage_ros.engine.escape import verify_path  # noqa: E402
from cage_ros.engine.geometry import piece_set  # noqa: E402
from cage_ros.engine.query import check_cage  # noqa: E402
from cage_ros.engine.result import GridSpec, Verdict  # noqa: E402
from escape_oracle import check_path, paper_hand_scene  # noqa: E402
import general_family as gf  # noqa: E402

H = 0.0005  # the layer proof's voxel (certify.LAYER_LEVEL below the 1 mm grid)
DELTA = H / 2 * math.sqrt(3)  # half-diagonal of a layer voxel: ~0.433 mm
RADII_DEG = (0.5, 1.5, 3.0, 6.0, 10.0, 14.0)


def beta_of(r):
    return 2 * np.sin(np.asarray(r, float) / 2)


# ---------------------------------------------------------------- the independent oracle

def object_frame(x, R, A, D):
    """
    Return hand segments ``A + t·D`` (t in [0, 1]) in the object frame of poses.

    Poses ``(x[n], R[n])`` (R object -> world); returns starts (N, M, 3) and vectors (N, M, 3).
    """
    a0 = np.einsum('nmj,nji->nmi', A[None] - x[:, None], R)
    d = np.einsum('mj,nji->nmi', D, R)
    return a0, d


def meets_open_box(a0, d, e):
    """
    (N, M).

    Does segment m meet the open box |a_k| < e_k at pose n?  Liang–Barsky on open slabs: the set of
    t in [0, 1] strictly inside every slab is non-empty.
    """
    lo = np.zeros(a0.shape[:2])
    hi = np.ones(a0.shape[:2])
    for k in range(3):
        dk, pk = d[..., k], a0[..., k]
        flat = dk == 0
        with np.errstate(divide='ignore', invalid='ignore'):
            t1, t2 = (-e[k] - pk) / dk, (e[k] - pk) / dk
        lo = np.where(flat, np.where(np.abs(pk) < e[k], lo, np.inf),
                      np.maximum(lo, np.minimum(t1, t2)))
        hi = np.where(flat, hi, np.minimum(hi, np.maximum(t1, t2)))
    return lo < hi


def depth(a0, d, e):
    """
    (N, M).

    Max over t in [0, 1] of min_k (e_k − |a0_k + t·d_k|), exactly: the function is concave and
    piecewise linear, so its maximum is at t = 0, 1, a kink of one term or a crossing of two terms.
    Positive iff the segment meets the open box.
    """
    cand = [np.zeros(a0.shape[:2]), np.ones(a0.shape[:2])]
    with np.errstate(divide='ignore', invalid='ignore'):
        for k in range(3):
            cand.append(-a0[..., k] / d[..., k])
        for k, j in itertools.combinations(range(3), 2):
            for sk, sj in itertools.product((-1, 1), repeat=2):
                cand.append((e[k] - e[j] - sk * a0[..., k] + sj * a0[..., j])
                            / (sk * d[..., k] - sj * d[..., j]))
    t = np.clip(np.nan_to_num(np.stack(cand, axis=-1), nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    pts = a0[..., None, :] + t[..., None] * d[..., None, :]
    return np.max(np.min(e - np.abs(pts), axis=-1), axis=-1)


class Oracle:
    """Overlap of a box with the hand's segments at poses, by the two functions above."""

    def __init__(self, P, U, L, e):
        self.A, self.D, self.e = P, U * L[:, None], np.asarray(e, float)
        self.poses = 0

    def evaluate(self, x, R, chunk=400):
        """``(overlap (N,), depth (N,))`` of poses ``(x, R)``; the two must agree."""
        ov, dp = np.zeros(len(x), bool), np.zeros(len(x))
        for s in range(0, len(x), chunk):
            a0, d = object_frame(x[s:s + chunk], R[s:s + chunk], self.A, self.D)
            m = meets_open_box(a0, d, self.e)
            g = depth(a0, d, self.e)
            clear = np.abs(g) > 1e-12  # away from touching, both tests must say the same
            assert np.array_equal(m[clear], g[clear] > 0), "the oracle's two tests disagree"
            ov[s:s + chunk] = m.any(axis=1)
            dp[s:s + chunk] = g.max(axis=1)
        self.poses += len(x)
        return ov, dp


def in_ball(rng, n, radius, surface_share=0.5):
    """Return n points uniform in balls of ``radius`` (per point), a share on the sphere."""
    radius = np.broadcast_to(np.asarray(radius, float), (n,))
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    s = rng.random(n) ** (1 / 3)
    s[rng.random(n) < surface_share] = 1.0
    return v * (radius * s)[:, None]


def project_ball(v, radius):
    n = np.linalg.norm(v, axis=1)
    f = np.minimum(1.0, radius / np.maximum(n, 1e-300))
    return v * f[:, None]


def attack(oracle, rng, c, Rn, r, trans, shape='ball', n0=16, iters=12, k=4):
    """
    Look for a free pose in each cell.

    Reference point ``c + τ`` (``|τ| <= trans`` for a ball, ``|τ_k| <= trans`` for a cube),
    rotation ``Rn·exp(ω)``, ``|ω| <= r``. ``n0`` random draws per cell (half on the boundary), then
    ``iters`` rounds of ``k`` random steps from the least-overlapping pose (accepted when the
    overlap drops).  Returns per cell: the least depth seen, its pose ``(x, R)``, whether any
    evaluated pose was free, and the least depth of the random draws alone (to see that the climb
    helps).
    """
    nc = len(c)
    r = np.broadcast_to(np.asarray(r, float), (nc,))
    trans = np.broadcast_to(np.asarray(trans, float), (nc,))

    def draw_tau(n_each):
        rep = np.repeat(trans, n_each)
        if shape == 'ball':
            return in_ball(rng, len(rep), rep)
        t = rng.uniform(-1, 1, (len(rep), 3))
        u = rng.random(len(rep))
        face, ax = u < 0.5, rng.integers(3, size=len(rep))  # half on the cube's faces,
        t[face, ax[face]] = np.sign(t[face, ax[face]])
        t[u > 0.75] = np.sign(t[u > 0.75])  # a quarter at its corners
        return t * rep[:, None]

    def clamp_tau(t, lim):
        return project_ball(t, lim) if shape == 'ball' else np.clip(t, -lim[:, None], lim[:, None])

    def poses(idx, tau, om):
        return c[idx] + tau, Rn[idx] @ Rotation.from_rotvec(om).as_matrix()

    idx = np.repeat(np.arange(nc), n0)
    tau, om = draw_tau(n0), in_ball(rng, len(idx), np.repeat(r, n0))
    ov, dp = oracle.evaluate(*poses(idx, tau, om))
    free = np.zeros(nc, bool)
    np.logical_or.at(free, idx, ~ov)
    best = np.argmin(dp.reshape(nc, n0), axis=1) + np.arange(nc) * n0
    cur_t, cur_w, cur_d = tau[best], om[best], dp[best]
    drawn = cur_d.copy()
    idx = np.repeat(np.arange(nc), k)
    for it in range(iters):
        step = 0.5 * 0.75 ** it
        t = clamp_tau(np.repeat(cur_t, k, axis=0) + rng.normal(size=(nc * k, 3))
                      * (step * np.repeat(trans, k))[:, None], np.repeat(trans, k))
        w = project_ball(np.repeat(cur_w, k, axis=0) + rng.normal(size=(nc * k, 3))
                         * (step * np.repeat(r, k))[:, None], np.repeat(r, k))
        ov, dp = oracle.evaluate(*poses(idx, t, w))
        np.logical_or.at(free, idx, ~ov)
        dp = dp.reshape(nc, k)
        j = np.argmin(dp, axis=1)
        better = dp[np.arange(nc), j] < cur_d
        pick = np.arange(nc) * k + j
        cur_t[better], cur_w[better], cur_d[better] = (
            t[pick][better],
            w[pick][better],
            dp[np.arange(nc), j][better],
        )
    x, R = poses(np.arange(nc), cur_t, cur_w)
    return cur_d, x, R, free, drawn


# ---------------------------------------------------------------- fixtures

@pytest.fixture(scope='module')
def family():
    return gf.by_id()


@pytest.fixture(scope='module')
def brick(family):
    """brick-oc-1 with its 0.5 mm ball raster, window layer and root orientation cells."""
    s = family['brick-oc-1']
    hand, obj = s.hand_geometry(), s.object()
    grid = certify.ball_grid(hand, s.position, H)
    blocked = certify.ball_blocked(hand, obj.inradius, grid)
    start = grid.index_of(np.asarray(s.position, float))
    dist, j, sizes = lp.window_layer(~blocked, start)
    red = orientations.reduce(orientations.grid(lp.ROOT_ORIENTATIONS), obj.symmetry)
    P, U, L = lp.hand_segments(hand)
    return {'scene': s, 'hand': hand, 'obj': obj, 'grid': grid, 'blocked': blocked,
            'start': start, 'dist': dist, 'j': j, 'layer': grid.centre(np.argwhere(dist == j)),
            'inner': grid.centre(np.argwhere((dist >= 0) & (dist < j))),
            'bases': Rotation.from_quat(red.quaternions).as_matrix(), 'red': red,
            'theta': float(red.covering_radius), 'P': P, 'U': U, 'L': L,
            'e': np.asarray(obj.dimensions, float) / 2}


def oracle_scene(scene, half):
    """escape_oracle's own paper hand at this scene's joints, with a box of ``half``."""
    return paper_hand_scene(angles_deg=np.degrees(gf.finger_angles(scene.joints)), half=half)


# ---------------------------------------------------------------- 0. the proof's inputs

def test_hand_segments_are_points_of_the_hand_and_its_links(brick):
    """
    The proof only looks at segments.

    They must lie in the hand (a segment outside it would prove overlaps that do not exist), and
    they must be the links of the independent paper hand of escape_oracle.py (so the oracle below
    is about the real hand).
    """
    P, U, L, hand = brick['P'], brick['U'], brick['L'], brick['hand']
    assert np.allclose(np.linalg.norm(U, axis=1), 1.0) and np.all(L > 0)
    t = np.linspace(0, 1, 11)
    pts = (P[:, None] + t[None, :, None] * (U * L[:, None])[:, None]).reshape(-1, 3)
    assert np.max(piece_set(hand).distances(pts)) <= 1e-12
    links = oracle_scene(brick['scene'], brick['e'])
    ours = np.concatenate([P, P + U * L[:, None]], axis=1)
    for a, b in zip(links.seg_a, links.seg_b):
        gap = np.minimum(np.linalg.norm(ours - np.r_[a, b], axis=1),
                         np.linalg.norm(ours - np.r_[b, a], axis=1))
        assert gap.min() < 1e-9, "a link of the paper hand is not among the proof's segments"
    assert len(P) > len(links.seg_a)  # and the palm's edges


def test_root_cells_cover_every_orientation_up_to_the_box_symmetry(brick):
    """
    Every rotation Q lies within θ of some root ``B`` times a box symmetry ``G``.

    (Object frame: ``B @ G``.)  ``G`` maps the box onto itself; the ω-cube bound (the
    exponential map does not lengthen) holds on random cubes.
    """
    obj, theta, bases = brick['obj'], brick['theta'], brick['bases']
    G = Rotation.from_quat(np.asarray(obj.symmetry, float)).as_matrix()
    corners = np.array(list(itertools.product((-1, 1), repeat=3))) * brick['e']
    for g in G:
        moved = corners @ g.T
        assert all(np.min(np.linalg.norm(corners - m, axis=1)) < 1e-12 for m in moved)
    members = np.einsum('bij,gjk->bgik', bases, G).reshape(-1, 3, 3)
    rng = np.random.default_rng(7)
    worst = 0.0
    for Q in (
        Rotation.random(3000, random_state=rng.integers(1 << 30))
        .as_matrix()
        .reshape(-1, 100, 3, 3)
    ):
        tr = np.einsum('qji,mji->qm', Q, members)  # trace(Q^T M)
        ang = np.arccos(np.clip((tr.max(axis=1) - 1) / 2, -1, 1))
        worst = max(worst, float(ang.max()))
    assert worst <= theta + 1e-9
    assert worst > 0.6 * theta  # the radius is not absurdly loose either
    wi = rng.uniform(-theta, theta, (5000, 3))
    w = rng.uniform(0.0, theta / 2, 5000)
    om = wi + rng.uniform(-1, 1, (5000, 3)) * w[:, None]
    d = (Rotation.from_rotvec(wi).inv() * Rotation.from_rotvec(om)).magnitude()
    assert np.all(d <= np.linalg.norm(om - wi, axis=1) + 1e-12)
    assert np.all(d <= w * math.sqrt(3) + 1e-12)


# ---------------------------------------------------------------- 1. compiled == reference

def random_cells(brick, rng, n):
    """
    Cells near the layer (a third at its voxels, the rest at the voxels below it).

    Random rotations, radii 0.5°–14°.
    """
    src = np.concatenate([brick['layer'][rng.integers(len(brick['layer']), size=n // 3)],
                          brick['inner'][rng.integers(len(brick['inner']), size=n - n // 3)]])
    C = src + rng.uniform(-H, H, (n, 3))
    R = Rotation.random(n, random_state=rng.integers(1 << 30)).as_matrix()
    r = np.radians(rng.choice(RADII_DEG, size=n))
    return C, R, r


def test_compiled_cells_equal_the_numpy_reference(brick):
    rng = np.random.default_rng(11)
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    C, R, r = random_cells(brick, rng, 12000)
    for delta in (DELTA, 0.0, 2 * DELTA):
        got = lp.compiled_cells(C, R, beta_of(r), delta, P, U, L, e)
        ref = lp.blocked_cells(C, R, beta_of(r), delta, P, U, L, e)
        assert got.dtype == bool and got.shape == (len(C),)
        bad = np.flatnonzero(got != ref)
        assert len(bad) == 0, f'compiled != reference at cells {bad[:5]} (delta {delta})'
        share = got.mean()
        assert 0.15 < share < 0.85, (
            f'share proved {share:.2f}: the comparison would be near vacuous'
        )
        for rad in np.unique(r):  # and both outcomes at the small and the large radii
            assert got[r == rad].any()
        assert not got[r == r.max()].all()


# ---------------------------------------------------------------- 2. the soundness oracle

def hard_cells(brick, rng):
    """
    Cells the compiled test proves, biased to the hard ones (see the module docstring).

    ``(C, R, r, kind)``.
    """
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    layer, bases, theta = brick['layer'], brick['bases'], brick['theta']

    def test(C, R, r):
        return lp.compiled_cells(C, R, np.broadcast_to(beta_of(r), (len(C),)), DELTA, P, U, L, e)

    out = []
    # roots: (layer voxel, root orientation) pairs at θ
    n = 6000
    vi, bi = rng.integers(len(layer), size=n), rng.integers(len(bases), size=n)
    C0, R0 = layer[vi], bases[bi]
    ok0 = test(C0, R0, theta)
    tight = ok0 & ~test(C0, R0, 1.3 * theta)
    pick = rng.permutation(np.flatnonzero(tight))[:100]
    out.append((C0[pick], R0[pick], np.full(len(pick), theta), 'root'))
    # level 1: the 4³ ω-cubes of unproven roots, proved children (border cells)
    m, hw = lp.ROOT_SPLIT, theta / lp.ROOT_SPLIT
    offs = np.array(list(itertools.product(range(m), repeat=3))) * 2 + 1 - m
    un = np.flatnonzero(~ok0)[:150]
    w1 = np.repeat(offs[None] * hw, len(un), axis=0).reshape(-1, 3)
    C1, B1 = np.repeat(C0[un], len(offs), axis=0), np.repeat(R0[un], len(offs), axis=0)
    R1 = B1 @ Rotation.from_rotvec(w1).as_matrix()
    r1 = hw * math.sqrt(3)
    ok1 = test(C1, R1, r1)
    pick = rng.permutation(np.flatnonzero(ok1))[:100]
    out.append((C1[pick], R1[pick], np.full(len(pick), r1), 'border-1'))
    # level 2: the 8 children of unproven level-1 cubes
    un = np.flatnonzero(~ok1)[:200]
    o2 = np.array(list(itertools.product((-1, 1), repeat=3))) * hw / 2
    w2 = (w1[un][:, None] + o2[None]).reshape(-1, 3)
    C2, B2 = np.repeat(C1[un], 8, axis=0), np.repeat(B1[un], 8, axis=0)
    R2 = B2 @ Rotation.from_rotvec(w2).as_matrix()
    r2 = hw / 2 * math.sqrt(3)
    ok2 = test(C2, R2, r2)
    pick = rng.permutation(np.flatnonzero(ok2))[:80]
    out.append((C2[pick], R2[pick], np.full(len(pick), r2), 'border-2'))
    # random rotations near the layer, proved at r but not at 1.3 r
    n = 8000
    C = layer[rng.integers(len(layer), size=n)] + rng.uniform(-H / 2, H / 2, (n, 3))
    R = Rotation.random(n, random_state=rng.integers(1 << 30)).as_matrix()
    r = np.radians(rng.choice(RADII_DEG, size=n))
    tight = test(C, R, r) & ~test(C, R, 1.3 * r)
    pick = rng.permutation(np.flatnonzero(tight))[:120]
    out.append((C[pick], R[pick], r[pick], 'tight'))
    for C, R, r, kind in out:
        assert len(C) >= 40, f'too few hard cells of kind {kind}: {len(C)}'
    return out


def test_every_pose_of_a_claimed_blocked_cell_overlaps_the_hand(brick):
    """
    The most important test.

    Thousands of poses in claimed-blocked hard cells, each must overlap the hand (oracle), a
    handful cross-checked with the engine's exact test and with escape_oracle's independent hand.
    """
    rng = np.random.default_rng(2026)
    oracle = Oracle(brick['P'], brick['U'], brick['L'], brick['e'])
    scene = oracle_scene(brick['scene'], brick['e'])
    hardest, climbed = [], []
    for C, R, r, kind in hard_cells(brick, rng):
        d, x, Rp, free, drawn = attack(oracle, rng, C, R, r, DELTA)
        for i in np.flatnonzero(free | (d <= 0))[:3]:
            pytest.fail(f'UNSOUND: {kind} cell claimed blocked has a free pose: centre '
                        f'{C[i].tolist()}, '
                        f'R {R[i].tolist()}, beta {float(beta_of(r[i]))!r}, delta {DELTA!r}; '
                        f'free pose x {x[i].tolist()} R {Rp[i].tolist()} (depth {d[i]:.3e})')
        hardest += [(d[i], x[i], Rp[i]) for i in np.argsort(d)[:3]]
        climbed.append(d < drawn)
    assert oracle.poses >= 20000
    hardest.sort(key=lambda t: t[0])
    for dd, x, Rp in hardest[:8]:  # the least-overlapping poses found: the engine agrees
        assert point_in_collision(brick['hand'], brick['obj'], x, Rp)
        assert scene.collides(x, Rp, 0.0)
    # the climb pushes towards the edge (the cells' true margins are what the test's
    # conservatism leaves: ~0.5 mm at the border cells, ~1.4 mm at the roots)
    assert np.mean(np.concatenate(climbed)) > 0.5
    assert hardest[0][0] < 1e-3


def test_the_refinement_proves_only_whole_root_cells_that_collide(brick):
    """
    Run ``layer_refine`` end to end on single root cells that need refinement.

    Root cells: one layer voxel, one root orientation.  Where it returns 1, every pose with the
    reference point in the closed voxel cube and the rotation within θ of the root overlaps
    the hand.  Also with a small ``rho``, which makes it split voxels as well as rotations.
    """
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    layer, bases, theta = brick['layer'], brick['bases'], brick['theta']
    rng = np.random.default_rng(5)
    n = 3000
    vi, bi = rng.integers(len(layer), size=n), rng.integers(len(bases), size=n)
    unproven = ~lp.compiled_cells(layer[vi], bases[bi], np.full(n, float(beta_of(theta))), DELTA,
                                  P, U, L, e)
    oracle = Oracle(P, U, L, e)
    proved = collections.Counter()
    for rho in (lp.RHO_SHARE * float(np.linalg.norm(e)), 0.004):
        Cs, Rs, deep = [], [], []
        for k in np.flatnonzero(unproven)[:60]:
            counts = np.zeros(2 * (lp.MAX_DEPTH + 1), np.int64)
            st = lp._compiled.layer_refine(P, U, L, e, np.ascontiguousarray(layer[vi[k]][None]),
                                           np.ascontiguousarray(bases[bi[k]].reshape(1, 9)), theta,
                                           H / 2,
                                           lp.ROOT_SPLIT, lp.MAX_DEPTH, time.perf_counter() + 30,
                                           counts,
                                           np.zeros(1, np.uint8), rho, np.full(1, 255, np.uint8))
            assert st in (0, 1)
            c = counts.reshape(-1, 2)
            assert c[0, 0] == 1 and c[0, 1] == 1  # it was unproven at the root, as computed here
            if st == 1:
                Cs.append(layer[vi[k]])
                Rs.append(bases[bi[k]])
                deep.append(int(np.max(np.flatnonzero(c[:, 0]))))
        proved[rho] = len(Cs)
        assert len(Cs) >= 15, f'too few refined root cells proved (rho {rho})'
        assert max(deep) >= 3  # some needed three levels of splits or more
        C, R = np.array(Cs), np.array(Rs)
        for _ in range(2):
            d, x, Rp, free, drawn = attack(oracle, rng, C, R, theta, H / 2, shape='cube', n0=24,
                                           iters=14)
            for i in np.flatnonzero(free | (d <= 0))[:3]:
                pytest.fail(f'UNSOUND: layer_refine proved the root cell voxel {C[i].tolist()} '
                            f'(half-width {H / 2}) x base {R[i].tolist()} (theta {theta!r}, rho '
                            f'{rho}), '
                            f'but the pose x {x[i].tolist()} R {Rp[i].tolist()} is free (depth '
                            f'{d[i]:.3e})')
    assert oracle.poses >= 10000


def test_the_oracle_catches_planted_violations(brick):
    """
    The oracle can fail.

    Cells 'proved' by a broken claim (rotation and translation margins left out: beta and delta
    passed as zero) while their true radii are the real ones; the attack finds free poses in some
    of them, several of them free by the engine's exact test and by escape_oracle's hand too.
    """
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    rng = np.random.default_rng(99)
    inner = brick['inner']  # below the layer: at the layer even the broken claims hold
    n = 4000
    C = inner[rng.integers(len(inner), size=n)]
    R = Rotation.random(n, random_state=3).as_matrix()
    r = np.full(n, math.radians(6.0))
    sound = lp.compiled_cells(C, R, beta_of(r), DELTA, P, U, L, e)
    broken = lp.compiled_cells(C, R, np.zeros(n), 0.0, P, U, L, e)
    planted = np.flatnonzero(broken & ~sound)[:150]
    assert len(planted) >= 50
    oracle = Oracle(P, U, L, e)
    d, x, Rp, free, drawn = attack(oracle, rng, C[planted], R[planted], r[planted], DELTA)
    caught = np.flatnonzero(free)
    assert len(caught) >= 20, (
        "the oracle found (almost) no free pose in cells a broken test 'proved'"
    )
    scene = oracle_scene(brick['scene'], e)
    really = (
        0  # free by the segments; the palm's faces may still be hit: the two exact tests agree
    )
    for i in caught[:20]:
        engine = point_in_collision(brick['hand'], brick['obj'], x[i], Rp[i])
        assert engine == scene.collides(x[i], Rp[i], 0.0)
        really += not engine
    assert really >= 3
    # and the sound test proves none of the cells where free poses were found
    assert not lp.compiled_cells(C[planted][caught], R[planted][caught],
                                 beta_of(r[planted][caught]),
                                 DELTA, P, U, L, e).any()


def test_the_cell_test_claims_nothing_false_at_large_radii(brick):
    """
    The cell test is a public function of the kernel.

    A claim it makes must hold at any radius, not only at the proof's (θ ≈ 14°). At r > 60° (beta >
    1) the across-plane pierce test's reach ``A/(1 − beta)`` turns negative; no claim may follow
    from that.
    """
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    rng = np.random.default_rng(5)
    src = np.concatenate([brick['layer'], brick['inner']])
    oracle = Oracle(P, U, L, e)
    for deg in (30.0, 61.0, 90.0, 180.0):
        n = 3000
        C = src[rng.integers(len(src), size=n)]
        R = Rotation.random(n, random_state=3).as_matrix()
        r = np.full(n, math.radians(deg))
        claimed = np.flatnonzero(lp.compiled_cells(C, R, beta_of(r), DELTA, P, U, L, e))[:150]
        if len(claimed) == 0:
            continue
        d, x, Rp, free, drawn = attack(oracle, rng, C[claimed], R[claimed], r[claimed], DELTA)
        for i in np.flatnonzero(free)[:1]:
            k = claimed[i]
            pytest.fail(f'UNSOUND at r = {deg}°: cell centre {C[k].tolist()} R {R[k].tolist()} '
                        'beta '
                        f'{float(beta_of(r[k]))!r} delta {DELTA!r} claimed blocked; free pose x '
                        f'{x[i].tolist()} R {Rp[i].tolist()} ({int(free.sum())} of {len(claimed)} '
                        f'claimed cells have free poses)')


def cells_around(rng, x, R, per=6):
    """
    Cells that contain the poses ``(x, R)``.

    Centre within DELTA of x, nominal rotation ``R·exp(−ω)`` with ``|ω| <= r`` for radii of
    RADII_DEG (so the pose is in the cell).
    """
    n = len(x)
    idx = np.repeat(np.arange(n), per)
    r = np.radians(rng.choice(RADII_DEG, size=len(idx)))
    r[::per] = math.radians(RADII_DEG[0])
    C = x[idx] - in_ball(rng, len(idx), np.full(len(idx), DELTA * (1 - 1e-9)))
    om = in_ball(rng, len(idx), r * (1 - 1e-9))
    Rn = R[idx] @ Rotation.from_rotvec(-om).as_matrix()
    return C, Rn, r


def test_no_free_pose_lies_in_a_cell_claimed_blocked(brick):
    """
    The other direction.

    Random poses in the ball-free region around the pocket's walls and outside the window that the
    oracle finds free (among them the barely free ones), and cells around each that contain it;
    none may be claimed blocked, by the compiled test or by the reference.
    """
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    rng = np.random.default_rng(17)
    dist, j = brick['dist'], brick['j']
    # the layers of B from the pocket's walls outwards (random poses from ~10 layers below
    # the window layer up to the first boundary layer collide: the free ones are further in
    # or at the outside)
    beside = brick['grid'].centre(np.argwhere((dist >= j // 3) & (dist != j)))
    n = 12000
    x = beside[rng.integers(len(beside), size=n)] + rng.uniform(-H / 2, H / 2, (n, 3))
    R = Rotation.random(n, random_state=4).as_matrix()
    ov, dp = Oracle(P, U, L, e).evaluate(x, R)
    free = np.flatnonzero(~ov)
    assert len(free) >= 200, f'only {len(free)} free poses'
    assert np.sum(dp[free] > -2e-4) >= 20  # some are barely free
    C, Rn, r = cells_around(rng, x[free], R[free])
    for f in (lp.compiled_cells, lp.blocked_cells):
        claimed = np.flatnonzero(f(C, Rn, beta_of(r), DELTA, P, U, L, e))
        assert len(claimed) == 0, (f'UNSOUND ({f.__name__}): free pose x '
                                   f'{x[free][claimed[0] // 6].tolist()} '
                                   f'R {R[free][claimed[0] // 6].tolist()} lies in the cell '
                                   'centre '
                                   f'{C[claimed[0]].tolist()} R {Rn[claimed[0]].tolist()} beta '
                                   f'{float(beta_of(r[claimed[0]]))!r} delta {DELTA!r}, claimed '
                                   'blocked')


# ---------------------------------------------------------------- 3. breadth-first layers

def plain_bfs(region, start):
    dist = np.full(region.shape, -1, np.int32)
    if not region[start]:
        return dist
    dist[start] = 0
    todo = collections.deque([start])
    steps = [o for o in itertools.product((-1, 0, 1), repeat=3) if o != (0, 0, 0)]
    while todo:
        v = todo.popleft()
        for o in steps:
            w = (v[0] + o[0], v[1] + o[1], v[2] + o[2])
            if all(0 <= w[i] < region.shape[i] for i in range(3)) and region[w] and dist[w] < 0:
                dist[w] = dist[v] + 1
                todo.append(w)
    return dist


def plain_touch(dist):
    """Return the first layer with a voxel on the grid's boundary (-1: none)."""
    edge = np.ones(dist.shape, bool)
    edge[1:-1, 1:-1, 1:-1] = False
    d = dist[edge & (dist >= 0)]
    return int(d.min()) if len(d) else -1


def test_bfs_layers_equal_a_plain_breadth_first_search():
    deepest = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        shape = tuple(int(v) for v in rng.integers(1, 13, size=3))
        region = rng.random(shape) < rng.uniform(0.25, 0.7)
        inside = [tuple(int(a) for a in v) for v in np.argwhere(region)]
        outside = [tuple(int(a) for a in v) for v in np.argwhere(~region)]
        starts = [inside[i] for i in rng.permutation(len(inside))[:3]] if inside else []
        starts += [outside[i] for i in rng.permutation(len(outside))[:2]] if outside else []
        for s in starts:
            want = plain_bfs(region, s)
            got, touch = lp.bfs_layers(region, s)
            assert got.dtype == np.int32 and got.shape == region.shape
            assert np.array_equal(got, want), (seed, shape, s)
            assert touch == plain_touch(want), (seed, shape, s)
            cut, touch2 = lp.bfs_layers(region, s, stop_at_boundary=True)
            assert touch2 == touch  # stopped with the first boundary layer: later voxels -1
            upto = want if touch < 0 else np.where(want <= touch, want, -1)
            assert np.array_equal(cut, upto), (seed, shape, s)
            if not region[s]:
                assert np.all(got == -1) and touch == -1
            deepest = max(deepest, int(got.max()))
    # a corridor: the layers are exactly the distances along it
    region = np.zeros((5, 20, 5), bool)
    region[2, :, 2] = True
    got, touch = lp.bfs_layers(region, (2, 0, 2))
    assert np.array_equal(got[2, :, 2], np.arange(20)) and touch == 0
    got, touch = lp.bfs_layers(region, (2, 5, 2), stop_at_boundary=True)
    assert touch == 5 and got[2, 0, 2] == 5 and got[2, 10, 2] == 5 and got[2, 11, 2] == -1
    assert deepest >= 4  # the random grids were not trivially shallow


def test_the_layer_is_a_cut_of_the_ball_free_region(brick):
    """
    Step 2, checked without the module.

    The voxels below the layer (``inside``) hold the start, do not touch the grid's boundary, and
    every free voxel 26-adjacent to them is inside or in the layer; so a chain from the start to
    the boundary meets the layer.
    """
    free, dist, j = ~brick['blocked'], brick['dist'], brick['j']
    inside, layer = (dist >= 0) & (dist < j), dist == j
    assert inside[brick['start']] and layer.sum() > 0
    grown = ndimage.binary_dilation(inside, structure=np.ones((3, 3, 3), bool))
    assert not np.any(grown & free & ~inside & ~layer)
    edge = np.ones(inside.shape, bool)
    edge[1:-1, 1:-1, 1:-1] = False
    assert not np.any((inside | layer) & edge)
    assert not np.any(layer & brick['blocked'])


# ------------------------------------------------------- 4. no proof where an escape exists

def ball_inputs(hand, obj, x0):
    grid = certify.ball_grid(hand, x0, H)
    return grid, certify.ball_blocked(hand, obj.inradius, grid)


def path_poses(path, per_step=60):
    """Poses along a path as the engine moves (straight translation or slerp in place)."""
    xs, Rs = [], []
    ts = np.linspace(0, 1, per_step)
    for (xa, qa), (xb, qb) in zip(path[:-1], path[1:]):
        xa, xb = np.asarray(xa, float), np.asarray(xb, float)
        rot = Slerp([0, 1], Rotation.from_quat([qa, qb]))(ts).as_matrix()
        xs.append(xa + ts[:, None] * (xb - xa))
        Rs.append(rot)
    return np.concatenate(xs), np.concatenate(Rs)


def check_free_path_not_blocked(hand, obj, path, rng):
    """
    Every pose of a verified free path lies in no cell claimed blocked.

    Returns how many of its poses come within 1 mm of a segment (the path passes the hand).
    """
    P, U, L = lp.hand_segments(hand)
    e = np.asarray(obj.dimensions, float) / 2
    x, R = path_poses(path)
    ov, dp = Oracle(P, U, L, e).evaluate(x, R)
    assert not ov.any()  # the verified path is free by the oracle too
    C, Rn, r = cells_around(rng, x, R)
    claimed = lp.compiled_cells(C, Rn, beta_of(r), DELTA, P, U, L, e)
    assert not claimed.any(), (
        f'UNSOUND: a pose of a verified escape lies in a cell claimed blocked: {C[claimed][0]}'
    )
    return int(np.sum(dp > -1e-3))


@pytest.mark.parametrize('sid', ['cube-1', 'cube-2', 'cube-3', 'cube-4'])
def test_no_window_layer_proof_for_escaping_cubes(family, sid):
    s = family[sid]
    assert s.expected == 'escapes' and s.shape[1][0] < gf.CRITICAL_GAP
    hand, obj = s.hand_geometry(), s.object()
    grid, blocked = ball_inputs(hand, obj, s.position)
    out = lp.layer_proof(hand, obj, s.position, grid, blocked, time.perf_counter() + 60)
    assert not out.proved and out.status != 1
    # the proof got as far as the cells (a layer was found) and failed there
    assert out.status == 0 and out.layer > 0 and out.counts[:, 0].sum() > 0
    res = check_cage(hand, obj, s.position, s.orientation,
                     GridSpec(voxel_size=0.001, orientations=576),
                     mode='certified', time_budget=6.0)
    assert res.verdict != Verdict.CAGED
    if res.verdict == Verdict.ESCAPES:  # the escape's poses are in no blocked cell
        assert verify_path(hand, obj, res.escape_path, start=(s.position, s.orientation))[0]
        near = check_free_path_not_blocked(hand, obj, res.escape_path, np.random.default_rng(1))
        assert near >= 5


def test_near_threshold_cube_is_within_the_margin(family):
    """The parametrised cubes include one within 0.3 mm of the critical gap."""
    gaps = [gf.CRITICAL_GAP - family[s].shape[1][0] for s in ('cube-1', 'cube-2', 'cube-3',
                                                              'cube-4')]
    assert min(gaps) > 0 and min(gaps) < 0.0003


def test_no_window_layer_proof_for_a_shrunk_brick_that_escapes(family):
    s = family['brick-oc-1']
    hand = s.hand_geometry()
    obj = objects.box([d * 0.75 for d in s.shape[1]])
    res = check_cage(hand, obj, s.position, s.orientation,
                     GridSpec(voxel_size=0.001, orientations=4608),
                     mode='certified')
    assert res.verdict == Verdict.ESCAPES and res.certified
    start = (s.position, s.orientation)
    assert verify_path(hand, obj, res.escape_path, start=start) == (True, '')
    assert check_path(oracle_scene(s, np.asarray(obj.dimensions) / 2), res.escape_path,
                      start=start)[0]
    grid, blocked = ball_inputs(hand, obj, s.position)
    out = lp.layer_proof(hand, obj, s.position, grid, blocked, time.perf_counter() + 60)
    assert not out.proved and out.status != 1
    assert check_free_path_not_blocked(hand, obj, res.escape_path, np.random.default_rng(2)) >= 5


# ---------------------------------------------------------------- 5. positive, end to end

def test_brick_oc_1_is_certified_caged_by_the_window_layer(brick):
    s, hand, obj = brick['scene'], brick['hand'], brick['obj']
    res = check_cage(hand, obj, s.position, s.orientation,
                     GridSpec(voxel_size=0.001, orientations=4608),
                     mode='certified')
    assert res.verdict == Verdict.CAGED and res.certified
    assert 'window-layer' in res.detail
    v = np.asarray(res.caged_voxels)
    assert v.ndim == 2 and v.shape[1] == 3 and len(v) > 0
    lo, hi = hand.bounds()
    assert np.all((v > lo) & (v < hi))
    # the region is at the start: within the half-diagonals of a layer voxel and a query voxel
    assert np.min(np.linalg.norm(v - np.asarray(s.position),
                                 axis=1)) <= (H + 0.001) * math.sqrt(3) / 2

    out = lp.layer_proof(hand, obj, s.position, brick['grid'], brick['blocked'],
                         time.perf_counter() + 120)
    assert out.proved and out.status == 1 and out.layer == brick['j']
    c = np.asarray(out.counts)
    assert c.shape == (lp.MAX_DEPTH + 1, 2)
    assert np.all(c[:, 0] >= c[:, 1]) and np.all(c >= 0)
    last = int(np.max(np.flatnonzero(c[:, 0])))
    assert last >= 1 and c[last, 1] == 0 and np.all(c[last + 1:] == 0)
    assert np.all(c[:last, 1] > 0)  # each level was reached because the one above left cells
    # every root cell once: the blocks of 2x2x2 layer voxels times the root orientations
    assert c[0, 0] == len(np.unique(np.asarray(out.layer_voxels) // lp.ROOT_BLOCK,
                                    axis=0)) * len(brick['bases'])
    assert c[1, 0] <= lp.ROOT_SPLIT ** 3 * c[0, 1]
    assert np.all(c[2:last + 1, 0] <= 8 * c[1:last, 1])
    assert len(out.inside) == int(np.sum((brick['dist'] >= 0) & (brick['dist'] < brick['j'])))


# ---------------------------------------------------------------- 6. edges

def test_passed_deadline_stops_the_proof_at_once(brick):
    s = brick['scene']
    for threads in (1, 2):
        out = lp.layer_proof(brick['hand'], brick['obj'], s.position, brick['grid'],
                             brick['blocked'],
                             time.perf_counter() - 1.0, threads=threads)
        assert not out.proved and out.status == -1
        # the kernel looks at the clock every 256 cells: no more than that per thread
        assert 0 < out.counts[:, 0].sum() <= 256 * threads


@pytest.mark.parametrize('obj', [objects.sphere([0.008]), objects.cylinder([0.02, 0.007])],
                         ids=['sphere', 'cylinder'])
def test_non_box_objects_are_not_attempted(brick, obj):
    s = brick['scene']
    out = lp.layer_proof(brick['hand'], obj, s.position, brick['grid'], brick['blocked'],
                         time.perf_counter() + 60)
    assert not out.proved and out.status == -3 and out.counts is None


def test_a_blocked_start_voxel_is_not_proved(brick):
    s = brick['scene']
    blocked = brick['blocked'].copy()
    blocked[brick['start']] = True
    out = lp.layer_proof(brick['hand'], brick['obj'], s.position, brick['grid'], blocked,
                         time.perf_counter() + 60)
    assert not out.proved and out.status != 1 and 'blocked' in out.note


def test_kernels_reject_malformed_arguments(brick):
    P, U, L, e = brick['P'], brick['U'], brick['L'], brick['e']
    C = np.ascontiguousarray(brick['layer'][:2])
    B = np.ascontiguousarray(brick['bases'][:3].reshape(-1, 9))
    theta = brick['theta']

    def refine(**kw):
        a = {'P': P, 'U': U, 'L': L, 'e': e, 'C': C, 'B': B, 'theta': theta, 'hv': H / 2,
             'split': 4, 'depth': lp.MAX_DEPTH, 'deadline': time.perf_counter() + 5,
             'counts': np.zeros(2 * (lp.MAX_DEPTH + 1), np.int64),
             'stop': np.zeros(1, np.uint8), 'rho': 0.04, 'masks': np.full(len(C), 255, np.uint8)}
        a.update(kw)
        return lp._compiled.layer_refine(*a.values())

    bad = [{'U': U[:-1]}, {'P': P[:, :2].copy()}, {'e': e[:2].copy()}, {'C': np.zeros(10)},
           {'B': np.zeros(8)}, {'counts': np.zeros(5, np.int64)},
           {'stop': np.zeros(2, np.uint8)},
           {'masks': np.zeros(len(C) + 1, np.uint8)}, {'masks': np.zeros(len(C), np.int64)},
           {'split': 1}, {'depth': 31}, {'depth': -1}, {'P': P.astype(np.float32)},
           {'counts': np.zeros(2 * (lp.MAX_DEPTH + 1), np.int32)},
           {'L': np.ascontiguousarray(L).astype(int)},
           {'P': np.asfortranarray(np.tile(P, (1, 2)))[:, :3]}, {'theta': 'x'},
           {'C': [1.0, 2.0, 3.0]}]
    for kw in bad:
        with pytest.raises((ValueError, TypeError)):
            refine(**kw)
    ro = np.zeros(2 * (lp.MAX_DEPTH + 1), np.int64)
    ro.flags.writeable = False
    with pytest.raises((ValueError, TypeError)):
        refine(counts=ro)
    with pytest.raises(TypeError):
        lp._compiled.layer_refine(P, U, L, e)
    out = np.zeros(2, np.uint8)
    R9 = np.ascontiguousarray(np.tile(np.eye(3).reshape(1, 9), (2, 1)))
    for args in [(P, U, L, e, C, R9[:1], np.zeros(2), DELTA, out),
                 (P, U, L, e, C, R9, np.zeros(3), DELTA, out),
                 (P, U, L, e, C[:1], R9, np.zeros(2), DELTA, out),
                 (P, U, L, e, C, R9, np.zeros(2), DELTA, np.zeros(2, np.int64))]:
        with pytest.raises((ValueError, TypeError)):
            lp._compiled.layer_cells(*args)
    with pytest.raises(TypeError):
        lp._compiled.layer_cells(P, U, L)
    # after all that the kernel still works
    counts = np.zeros(2 * (lp.MAX_DEPTH + 1), np.int64)
    assert refine(counts=counts) in (0, 1) and counts[0] == len(C) * len(B)
