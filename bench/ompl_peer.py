"""
The OMPL peer of issue 12.

How fast does a sampling-based motion planner find an escape on the general-shape family
(bench/general_family.py), next to our certified verdicts.

    .venv/bin/python bench/ompl_peer.py                      # the whole family (long)
    .venv/bin/python bench/ompl_peer.py --quick              # a subset, short budgets
    .venv/bin/python bench/ompl_peer.py --scenes plate-1,cube-4 --peer-budget 10 --budget 5

The peer
--------
OMPL 2.0.1 (the ``ompl`` wheel, nanobind bindings): RRT and KPIECE1 in SE(3) (the rotation
subspace weighted by the object's circumradius, so distances are metres of displacement),
position bounds = the hand's bounding box grown by the object's circumradius + 5 mm, the
goal region = the poses where the object's bounding sphere is clear of the hand's bounding
box (``cage_ros.engine.escape.final_pose_is_clear``, the same end condition as ``verify_path``),
sampled with a goal bias.  Each seeded run is its own process (OMPL's seed takes effect
only before its first RNG exists); one process runs every scene of the run in turn.

* **Collision check** (:class:`SolidSAT`): exact, written here, separate from the engine:
  separating-axis tests of each convex piece of the object's solid against the hand's
  segments (axes: the piece's face normals and the crosses of its edges with the segment)
  and against the palm (face normals of both, edge crosses); the largest gap over the
  axes (unit) is a lower bound on the distance, positive iff the two are disjoint.
  Meshes are checked through an exact convex decomposition of their solid
  (``general_family.solid_pieces``).  Compiled with numba (a benchmark-only dependency);
  ``--measure`` prints its cost per pose next to the engine's ``clearance``.
* **Motion** (the project's path form, cage_ros/engine/escape.py): an OMPL edge ``s1 → s2`` is
  the rotation at ``s1``'s position from ``q1`` to ``q2`` (shortest slerp), then the
  translation at ``q2`` to ``s2``'s position.  The motion validator proves each of the two
  by conservative advancement on the clearance bound (from ``t`` with clearance ``c``,
  no point moves farther than ``c`` before ``t + c/reach``), after a quick refusal test
  (samples every 1 mm of displacement); an edge that comes within 2 µm or needs more
  than 400 evaluations is refused.  So every edge OMPL keeps is collision-free as a
  continuous motion — and still every found path is converted to the project's poses and
  re-checked with ``cage_ros.engine.escape.verify_path``; a path that fails it counts as no escape
  (and is reported).
* **Time** is OMPL's planning time up to the first exact solution plus the conversion;
  a failure counts as the budget.

Our side
--------
``cage_ros.engine.query.check_cage`` in certified mode, 1 mm voxels, 4608 orientations, the
given ``--budget`` (default: the engine's default, 20 s), in one process after a warm-up
query, with the evaluation cache cleared before each scene (a new posture for a running
node): ``compute_time`` is "warm".
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import time

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import general_family  # noqa: E402, I100

PLANNERS = ('RRT', 'KPIECE1')
#: a pose whose clearance bound is at most this (m) counts as touching
CONTACT_TOL = 1e-8
#: most clearance evaluations per OMPL edge's proof (beyond: the edge is refused)
MAX_EDGE_EVALS = 400
#: an edge whose proof meets a clearance below this (m) is refused (conservative)
MIN_PROOF_CLEARANCE = 2e-6
#: displacement (m) between the quick-refusal samples of an edge
PRECHECK_STEP = 0.001
#: the peer's runs in the quick bench and the scenes of `--quick`
QUICK_SCENES = ('plate-1', 'plate-6', 'rod-1', 'rod-5', 'brick-1', 'brick-5', 'cylinder-1',
                'bracket-1', 'ring-1', 'cube-1', 'cube-4', 'cube-7', 'brick-oc-1')


# ======================================================================================
# The peer's exact collision check
# ======================================================================================

def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1)
    ok = n > 1e-9
    return v / np.where(ok, n, 1.0)[..., None], ok


class SolidSAT:
    """
    Exact collision and a distance lower bound between a hand and a convex-piece object.

    Exact collision and a distance lower bound between a hand (segments and convex
    polytopes) and an object given as convex solid pieces (object frame vertices).

    The arithmetic is :func:`_sat_clearance` (numba); this class packs the arrays.
    """

    def __init__(self, hand, pieces: list[np.ndarray]):
        from scipy.spatial import ConvexHull

        if len(hand.spheres):
            raise ValueError("the peer's check does not handle hand spheres")
        is_seg = [len(p.vertices) == 2 and len(p.face_normals) == 0 for p in hand.pieces]
        segs = [p for p, k in zip(hand.pieces, is_seg) if k]
        self.seg_a = np.ascontiguousarray([s.vertices[0] for s in segs],
                                          dtype=float).reshape(-1, 3)
        self.seg_b = np.ascontiguousarray([s.vertices[1] for s in segs],
                                          dtype=float).reshape(-1, 3)
        self.seg_d = np.ascontiguousarray(_unit(self.seg_b - self.seg_a)[0])
        polys = [(p.vertices, p.face_normals, p.edge_dirs) for p,
                 k in zip(hand.pieces, is_seg) if not k]
        self.hand_polys = _pack(polys)
        self.under = float(hand.under_approximation)
        parts = []
        for v in pieces:
            v = np.asarray(v, float)
            hull = ConvexHull(v)
            # true edges only (qhull's triangulation adds face diagonals; they would be
            # harmless extra axes — any unit axis gives a valid bound — but cost time)
            edges = []
            for i, simplex in enumerate(hull.simplices):
                for k in range(3):
                    j = hull.neighbors[i][k]
                    if float(hull.equations[i, :3] @ hull.equations[j, :3]) < 1 - 1e-9:
                        a_, b_ = [simplex[m] for m in range(3) if m != k]
                        edges.append(v[b_] - v[a_])
            e, ok = _unit(np.array(edges))
            parts.append((v[hull.vertices], _dedupe(hull.equations[:, :3]), _dedupe(e[ok])))
        self.parts = _pack(parts)
        self.reach = max(float(np.max(np.linalg.norm(v, axis=1))) for v, _, _ in parts)
        self.clearance(np.zeros(3), np.eye(3))  # compile (or load from numba's cache) now

    def clearance(self, x: np.ndarray, r: np.ndarray) -> float:
        """Return a lower bound on the distance (m); > 0 iff the object misses the hand."""
        return float(_sat_clearance(np.asarray(x, float), np.ascontiguousarray(r, dtype=float),
                                    self.seg_a, self.seg_b, self.seg_d, *self.hand_polys,
                                    *self.parts,
                                    CONTACT_TOL)) - self.under

    def free(self, x, r) -> bool:
        return self.clearance(x, r) > CONTACT_TOL


def _pack(polys):
    """(vertices, normals, edges) lists → stacked arrays and (P+1,) offsets for numba."""
    out = []
    for k in range(3):
        arrs = [np.asarray(p[k], float).reshape(-1, 3) for p in polys]
        off = np.zeros(len(arrs) + 1, dtype=np.int64)
        off[1:] = np.cumsum([len(a) for a in arrs])
        out += [np.ascontiguousarray(np.concatenate(arrs) if arrs else np.zeros((0, 3))), off]
    return out


def _njit(f):
    from numba import njit

    return njit(cache=True, fastmath=False)(f)


@_njit
def _moved(pts, start, count, r, x):
    """``r·p + x`` for rows ``start:start+count`` of ``pts``."""
    out = np.empty((count, 3))
    for i in range(count):
        for c in range(3):
            out[i, c] = (
                x[c]
                + r[c, 0] * pts[start + i, 0]
                + r[c, 1] * pts[start + i, 1]
                + r[c, 2] * pts[start + i, 2]
            )
    return out


@_njit
def _span(pts, k0, k1, ax):
    """``(min, max)`` of ``pts[k]·ax`` over rows ``k0:k1``."""
    lo, hi = np.inf, -np.inf
    for k in range(k0, k1):
        p = pts[k, 0] * ax[0] + pts[k, 1] * ax[1] + pts[k, 2] * ax[2]
        lo = min(lo, p)
        hi = max(hi, p)
    return lo, hi


@_njit
def _unit_cross(u, w):
    """``(u × w / |u × w|, ok)``; ``ok`` False when u and w are parallel."""
    ax = np.array([u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2],
                   u[0] * w[1] - u[1] * w[0]])
    nrm = np.sqrt(ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2)
    if nrm <= 1e-9:
        return ax, False
    return ax / nrm, True


@_njit
def _segment_gap(a, b, v, ax):
    """Gap along unit ``ax`` between segment [a, b] and the points ``v``."""
    pa = a[0] * ax[0] + a[1] * ax[1] + a[2] * ax[2]
    pb = b[0] * ax[0] + b[1] * ax[1] + b[2] * ax[2]
    lo, hi = _span(v, 0, len(v), ax)
    return max(min(pa, pb) - hi, lo - max(pa, pb))


@_njit
def _sat_clearance(x, r, seg_a, seg_b, seg_d, hv, hvo, hn, hno, he, heo, pv, pvo, pn, pno, pe, peo,
                   stop):
    """
    max-over-axes separation, minimised over (hand piece, object piece) pairs.

    Returns early once it is <= ``stop``. Object piece vertices/normals/edges are in the object
    frame and are moved by ``x + r·v``.  Separating axes: segment × piece: the piece's face normals
    and crosses of its edges with the segment; polytope × piece: both face normals and all edge
    crosses (unit axes: each gap is a distance lower bound).
    """
    best = np.inf
    zero = np.zeros(3)
    for j in range(len(pvo) - 1):
        v = _moved(pv, pvo[j], pvo[j + 1] - pvo[j], r, x)
        fn = _moved(pn, pno[j], pno[j + 1] - pno[j], r, zero)
        ed = _moved(pe, peo[j], peo[j + 1] - peo[j], r, zero)
        for s in range(len(seg_a)):  # segments
            sep = -np.inf
            for i in range(len(fn)):
                sep = max(sep, _segment_gap(seg_a[s], seg_b[s], v, fn[i]))
            for i in range(len(ed)):
                ax, ok = _unit_cross(ed[i], seg_d[s])
                if ok:
                    sep = max(sep, _segment_gap(seg_a[s], seg_b[s], v, ax))
            best = min(best, sep)
            if best <= stop:
                return best
        for h in range(len(hvo) - 1):  # hand polytopes
            sep = -np.inf
            axes = [hn[k] for k in range(hno[h], hno[h + 1])] + [fn[i] for i in range(len(fn))]
            for k in range(heo[h], heo[h + 1]):
                for i in range(len(ed)):
                    ax, ok = _unit_cross(he[k], ed[i])
                    if ok:
                        axes.append(ax)
            for ax in axes:
                lo1, hi1 = _span(hv, hvo[h], hvo[h + 1], ax)
                lo2, hi2 = _span(v, 0, len(v), ax)
                sep = max(sep, max(lo1 - hi2, lo2 - hi1))
            best = min(best, sep)
            if best <= stop:
                return best
    return best


def _dedupe(dirs: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    out = []
    for d in np.asarray(dirs, float):
        if not any(abs(float(d @ o)) > 1 - tol for o in out):
            out.append(d)
    return np.array(out).reshape(-1, 3)


# ======================================================================================
# One planning run (in-process)
# ======================================================================================

@dataclass
class PeerRun:
    """
    One planner run on one scene.

    ``seconds``: time to the verified escape (the budget if none); ``found``: OMPL returned an
    exact solution; ``verified``: its path passed ``verify_path``.
    """

    scene: str
    planner: str
    seed: int
    budget: float
    found: bool
    verified: bool
    seconds: float
    poses: int = 0
    why: str = ''
    path: list | None = None


class _Motion:
    """
    Continuous checks of the project's motions (rotation, then translation), compiled.

    :func:`_edge_free`.
    """

    def __init__(self, sat: SolidSAT):
        from cage_ros.engine.rotations import quat_to_matrix

        self.sat, self.mat = sat, quat_to_matrix
        self.args = (sat.seg_a, sat.seg_b, sat.seg_d, *sat.hand_polys, *sat.parts)

    def edge_free(self, x1, q1, x2, q2) -> bool:
        """Rotation at x1 from q1 to q2 (shortest slerp), then translation at q2 to x2."""
        return bool(_edge_free(np.asarray(x1, float), np.asarray(q1, float), np.asarray(x2, float),
                               np.asarray(q2, float), self.sat.reach, self.sat.under, *self.args))


@_njit
def _quat_matrix(q):
    x, y, z, w = q[0], q[1], q[2], q[3]
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (y * y + z * z)
    r[0, 1] = 2 * (x * y - z * w)
    r[0, 2] = 2 * (x * z + y * w)
    r[1, 0] = 2 * (x * y + z * w)
    r[1, 1] = 1 - 2 * (x * x + z * z)
    r[1, 2] = 2 * (y * z - x * w)
    r[2, 0] = 2 * (x * z - y * w)
    r[2, 1] = 2 * (y * z + x * w)
    r[2, 2] = 1 - 2 * (x * x + y * y)
    return r


@_njit
def _qmul(a, b):
    return np.array([a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
                     a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
                     a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
                     a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2]])


@_njit
def _slerp_setup(qa, qb):
    """(axis·1, half angle) of the shortest rotation from qa to qb (as rotations.slerp)."""
    if qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3] < 0:
        qb = -qb
    conj = np.array([-qa[0], -qa[1], -qa[2], qa[3]])
    rel = _qmul(conj, qb)
    s = np.sqrt(rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2)
    if s < 1e-300:
        return np.zeros(3), 0.0
    return rel[:3] / s, np.arctan2(s, rel[3])


@_njit
def _pose_at(x1, q1, axis, half, x2, rot, t):
    """
    Return the motion's pose at ``t``.

    Rotation (x1 fixed, q1 turned about ``axis`` by ``2·half·t``) or translation (q1 fixed, x1 →
    x2); ``(position, matrix)``.
    """
    if rot:
        step = np.array([axis[0] * np.sin(t * half), axis[1] * np.sin(t * half),
                         axis[2] * np.sin(t * half), np.cos(t * half)])
        return x1, _quat_matrix(_qmul(q1, step))
    return x1 + t * (x2 - x1), _quat_matrix(q1)


@_njit
def _advance(x1, q1, axis, half, x2, rot, reach, under, geo, tol):
    """
    Is the motion (see :func:`_pose_at`) free?  ``reach``.

    The largest displacement of an object point over it. First a quick refusal (the end, then
    samples every :data:`PRECHECK_STEP` of displacement), then the proof by conservative
    advancement: from t with clearance c, every pose before ``t + c/reach`` is free.
    """
    seg_a, seg_b, seg_d, hv, hvo, hn, hno, he, heo, pv, pvo, pn, pno, pe, peo = geo
    n_pre = max(1, int(np.ceil(reach / PRECHECK_STEP)))
    for k in range(n_pre):
        xx, rr = _pose_at(x1, q1, axis, half, x2, rot, 1.0 if k == 0 else k / n_pre)
        c = _sat_clearance(xx, rr, seg_a, seg_b, seg_d, hv, hvo, hn, hno, he, heo,
                           pv, pvo, pn, pno, pe, peo, tol) - under
        if not c > tol:
            return False
    t, n = 0.0, 0
    while True:
        xx, rr = _pose_at(x1, q1, axis, half, x2, rot, t)
        c = _sat_clearance(xx, rr, seg_a, seg_b, seg_d, hv, hvo, hn, hno, he, heo,
                           pv, pvo, pn, pno, pe, peo, MIN_PROOF_CLEARANCE) - under
        n += 1
        if c <= MIN_PROOF_CLEARANCE or n > MAX_EDGE_EVALS:
            return False  # too close to prove quickly: refused (conservative)
        if t >= 1.0:
            return True
        t = min(1.0, t + c / (reach * (1.0 + 1e-9)))


@_njit
def _edge_free(x1, q1, x2, q2, radius, under, seg_a, seg_b, seg_d, hv, hvo, hn, hno, he, heo,
               pv, pvo, pn, pno, pe, peo):
    geo = (seg_a, seg_b, seg_d, hv, hvo, hn, hno, he, heo, pv, pvo, pn, pno, pe, peo)
    axis, half = _slerp_setup(q1, q2)
    if half > 0:
        # 2r·sin(φ·dt/2) <= r·φ·dt with φ = 2·half
        if not _advance(x1, q1, axis, half, x1, True, radius * 2 * half, under, geo, CONTACT_TOL):
            return False
    d = np.sqrt(np.sum((x2 - x1) ** 2))
    if d > 0:
        if not _advance(x1, q2, axis, 0.0, x2, False, d, under, geo, CONTACT_TOL):
            return False
    return True


def to_project_path(states: list[tuple[np.ndarray, np.ndarray]], start) -> list:
    """
    OMPL states → the project's poses.

    Per edge a rotation (at the edge's first position) then a translation (at the edge's second
    orientation); the first pose is ``start``.
    """
    from cage_ros.engine.rotations import rotation_angle

    x0, q0 = np.array(start[0], float), np.array(start[1], float)
    poses = [(x0, q0)]
    x_cur, q_cur = x0, q0
    for x, q in states[1:]:
        if rotation_angle(q_cur, q) > 0:
            poses.append((x_cur, q))
            q_cur = q
        if np.any(x != x_cur):
            poses.append((x, q_cur))
            x_cur = x
    return poses


def plan_run(scene, planner: str, seed: int, budget: float,
             sat: SolidSAT | None = None) -> PeerRun:
    """Plan an escape for ``scene`` with OMPL ``planner`` (seed already set) for ``budget`` s."""
    from cage_ros.engine.escape import final_pose_is_clear, verify_path
    import ompl.base as ob
    import ompl.geometric as og

    hand, obj = scene.hand_geometry(), scene.object()
    sat = sat or SolidSAT(hand, general_family.solid_pieces(scene.shape))
    motion = _Motion(sat)
    motion.edge_free(np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3),
                     np.array([0, 0, 0, 1.0]))  # compile
    lo, hi = hand.bounds()
    margin = sat.reach + 0.005
    space = ob.SE3StateSpace()
    bounds = ob.RealVectorBounds(3)
    for k in range(3):
        bounds.setLow(k, float(lo[k] - margin))
        bounds.setHigh(k, float(hi[k] + margin))
    space.setBounds(bounds)
    space.setSubspaceWeight(1, float(sat.reach))
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()

    def xq(s):
        rot = s.rotation()
        return (np.array([s.getX(), s.getY(), s.getZ()]), np.array([rot.x, rot.y, rot.z, rot.w]))

    def valid(s):
        x, q = xq(s)
        return sat.free(x, motion.mat(q))

    ss.setStateValidityChecker(valid)

    class Motion(ob.MotionValidator):

        def checkMotion(self, s1, s2, *rest):
            (x1, q1), (x2, q2) = xq(s1), xq(s2)
            return motion.edge_free(x1, q1, x2, q2)

    mv = Motion(si)
    si.setMotionValidator(mv)

    class Exit(ob.GoalSampleableRegion):
        """Poses whose bounding sphere is clear of the hand's bounding box."""

        def __init__(self, si_):
            super().__init__(si_)
            self.setThreshold(1e-12)
            self.rng = np.random.default_rng(seed)

        def distanceGoal(self, s):
            x = np.array([s.getX(), s.getY(), s.getZ()])
            gap = float(np.linalg.norm(np.maximum(np.maximum(lo - x, x - hi), 0.0)))
            return max(0.0, sat.reach + CONTACT_TOL - gap) + (
                0.0 if final_pose_is_clear(hand, obj, x) else 1e-9
            )

        def isSatisfied(self, s, *rest):
            return final_pose_is_clear(hand, obj, np.array([s.getX(), s.getY(), s.getZ()]))

        def sampleGoal(self, s):
            # a random direction from the hand's centre, on the far side of the goal shell
            while True:
                d = self.rng.normal(size=3)
                d /= np.linalg.norm(d)
                x = (lo + hi) / 2 + d * (float(np.linalg.norm(hi - lo)) / 2 + sat.reach + 0.002)
                x = np.clip(x, lo - margin + 1e-6, hi + margin - 1e-6)
                if final_pose_is_clear(hand, obj, x):
                    break
            q = self.rng.normal(size=4)
            q /= np.linalg.norm(q)
            s.setXYZ(*map(float, x))
            rot = s.rotation()
            rot.x, rot.y, rot.z, rot.w = map(float, q)

        def maxSampleCount(self):
            return 1_000_000

    goal = Exit(si)
    st = space.allocState()
    st.setXYZ(*map(float, scene.position))
    rot = st.rotation()
    rot.x, rot.y, rot.z, rot.w = map(float, scene.orientation)
    ss.setStartState(st)
    ss.setGoal(goal)
    p = {'RRT': og.RRT, 'KPIECE1': og.KPIECE1}[planner](si)
    if hasattr(p, 'setRange'):
        p.setRange(0.008)
    ss.setPlanner(p)
    t0 = time.perf_counter()
    ss.solve(float(budget))
    exact = bool(ss.haveExactSolutionPath())
    run = PeerRun(scene.id, planner, seed, budget, exact, False, budget)
    if not exact:
        run.why = 'no exact solution within the budget'
        return run
    states = [xq(s) for s in ss.getSolutionPath().getStates()]
    poses = to_project_path(states, (scene.position, scene.orientation))
    elapsed = time.perf_counter() - t0
    ok, why = verify_path(hand, obj, poses,
                          start=(np.array(scene.position), np.array(scene.orientation)))
    run.verified, run.poses, run.why = bool(ok), len(poses), why
    run.seconds = min(elapsed, budget) if ok else budget
    if ok:
        run.path = [(x.tolist(), q.tolist()) for x, q in poses]
    return run


def worker(planner: str, seed: int, budget: float, scene_ids: list[str], keep_paths: bool) -> None:
    """One seeded process: every scene in turn, one JSON line each."""
    import ompl.util as ou

    ou.RNG.setSeed(int(seed))
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    scenes = general_family.by_id()
    for sid in scene_ids:
        run = plan_run(scenes[sid], planner, seed, budget)
        if not keep_paths:
            run.path = None
        print(json.dumps(asdict(run)), flush=True)
    sys.stdout.flush()
    os._exit(0)  # the bindings' leak report at exit is noise here


def peer_runs(scene_ids, planners, seeds, budget, keep_paths=False, timeout_per_scene=60.0):
    """Run the peer in one fresh process per (planner, seed); returns the PeerRuns."""
    runs = []
    for planner in planners:
        for seed in seeds:
            cmd = [sys.executable, str(Path(__file__).resolve()), '--worker', '--planner', planner,
                   '--seed', str(seed), '--peer-budget', str(budget), '--scenes',
                   ','.join(scene_ids)]
            if keep_paths:
                cmd.append('--keep-paths')
            proc = subprocess.run(cmd, capture_output=True, text=True,
                                  timeout=len(scene_ids) * (budget + timeout_per_scene) + 60)
            got = {}
            for line in proc.stdout.splitlines():
                if line.startswith('{'):
                    d = json.loads(line)
                    got[d['scene']] = PeerRun(**d)
            for sid in scene_ids:
                runs.append(got.get(sid) or PeerRun(sid, planner, seed, budget, False, False,
                                                    budget,
                                                    why='worker failed: '
                                                        f'{proc.stderr.strip()[-200:]}'))
    return runs


# ======================================================================================
# Our certified verdicts
# ======================================================================================

@dataclass
class OurRun:
    scene: str
    verdict: str
    certified: bool
    compute_time: float
    path_ok: bool | None
    detail: str


def our_runs(scene_ids, budget: float | None, orientations: int = 4608, voxel: float = 0.001):
    from cage_ros.engine import objects
    from cage_ros.engine.escape import verify_path
    from cage_ros.engine.nominal import clear_cache
    from cage_ros.engine.query import check_cage
    from cage_ros.engine.result import DEFAULT_TIME_BUDGET, GridSpec
    from cage_ros.model.hand import Hand

    budget = DEFAULT_TIME_BUDGET if budget is None else budget
    spec = GridSpec(voxel_size=voxel, orientations=orientations)
    # warm-up: grids loaded, workers started
    check_cage(Hand.paper().geometry(), objects.box([0.02] * 3), [0, 0, 0.015], [0, 0, 0, 1],
               grid=spec, mode='certified', time_budget=budget)
    scenes = general_family.by_id()
    out = []
    for sid in scene_ids:
        s = scenes[sid]
        clear_cache()
        r = check_cage(s.hand_geometry(), s.object(), s.position, s.orientation, grid=spec,
                       mode='certified', time_budget=budget)
        ok = None
        if r.verdict.name == 'ESCAPES':
            ok = bool(verify_path(s.hand_geometry(), s.object(), r.escape_path,
                                  start=(np.array(s.position), np.array(s.orientation)))[0])
        out.append(OurRun(sid, r.verdict.name, bool(r.certified), float(r.compute_time), ok,
                          r.detail[:120]))
        print(f'  ours {sid:12s} {r.verdict.name:10s} {r.compute_time:7.3f} s', file=sys.stderr,
              flush=True)
    return out


def ball_escapes(scene, budget: float = 5.0) -> str:
    """
    Certified verdict for the object's inscribed ball (radius = smallest half-edge) at the start.

    The evidence that the ball alone would not be caged.
    """
    from cage_ros.engine import objects
    from cage_ros.engine.query import check_cage
    from cage_ros.engine.result import GridSpec

    r = min(scene.shape[1]) / 2
    res = check_cage(scene.hand_geometry(), objects.sphere([r]), scene.position, [0, 0, 0, 1],
                     grid=GridSpec(voxel_size=0.001, orientations=72), mode='certified',
                     time_budget=budget)
    return res.verdict.name


# ======================================================================================
# The bench
# ======================================================================================

def _median(xs):
    return statistics.median(xs) if xs else math.nan


def report(scene_ids, ours: list[OurRun], runs: list[PeerRun], planners, seeds, peer_budget,
           budget,
           balls: dict[str, str]) -> dict:
    scenes = general_family.by_id()
    ours_by = {o.scene: o for o in ours}
    rows, summary = [], {}
    faster, escapes_rows, warm, uncertain, uncertain_near, nonnear, near = 0, 0, [], 0, 0, 0, 0
    oc = []
    for sid in scene_ids:
        s = scenes[sid]
        o = ours_by.get(sid)
        per = {p: [r for r in runs if r.scene == sid and r.planner == p] for p in planners}
        med = {p: _median([r.seconds for r in per[p]]) for p in planners}
        solved = {p: sum(r.verified for r in per[p]) for p in planners}
        unverified = sum(r.found and not r.verified for p in planners for r in per[p])
        peer = min(med.values())
        known = s.expected
        if any(solved.values()) or (o and o.verdict == 'ESCAPES' and o.path_ok):
            known_now = 'escapes (verified path)'
        else:
            known_now = known + (
                ' (' + ('geometry' if s.kind == 'cube' else 'argument + peer') + ')'
                if known != 'unknown'
                else ''
            )
        ratio = (peer / o.compute_time) if o and o.compute_time > 0 else math.nan
        if o:
            warm.append(o.compute_time)
            if s.near_threshold:
                near += 1
                uncertain_near += o.verdict == 'UNCERTAIN'
            else:
                nonnear += 1
                uncertain += o.verdict == 'UNCERTAIN'
            if o.verdict == 'ESCAPES' or any(solved.values()):
                escapes_rows += 1
                faster += o.verdict == 'ESCAPES' and o.compute_time < peer
            if s.orientation_caged:
                oc.append((sid, o.verdict, o.compute_time, balls.get(sid, '-')))
        rows.append(
            [
                sid,
                s.describe_object(),
                s.hand_note[:34],
                known_now,
                (
                    o.verdict
                    + ('' if o.certified or o.verdict == 'UNCERTAIN' else ' (not certified)')
                )
                if o
                else '-',
                f'{o.compute_time:.2f}' if o else '-',
                *[f'{med[p]:.2f} ({solved[p]}/{len(per[p])})' for p in planners],
                f'{ratio:.2f}' if ratio == ratio else '-',
                ('near-threshold ' if s.near_threshold else '')
                + ('orientation-caged ' if s.orientation_caged else '')
                + (f'{unverified} unverified peer path(s)' if unverified else ''),
            ]
        )
    header = ['scene', 'object', 'hand', 'label (how known)', 'ours', 'ours s',
              *[f'{p} median s (verified/runs)' for p in planners], 'peer/ours', 'notes']
    print(f'\nGeneral family: ours = certified, 1 mm voxels, 4608 orientations, budget {budget:g} '
          's; '
          f"peer = OMPL {', '.join(planners)}, seeds {','.join(map(str, seeds))}, {peer_budget:g} "
          's per run '
          f"(a failure counts as {peer_budget:g} s); peer/ours uses the faster planner's median")
    print('| ' + ' | '.join(header) + ' |')
    print('|' + '---|' * len(header))
    for r in rows:
        print('| ' + ' | '.join(str(c) for c in r) + ' |')
    summary = {
        'escapes_scenes': escapes_rows,
        'ours_faster': faster,
        'ours_faster_share': faster / escapes_rows if escapes_rows else math.nan,
        'median_warm_compute_time': _median(warm),
        'uncertain_share_non_near': uncertain / nonnear if nonnear else math.nan,
        'uncertain_near': f'{uncertain_near}/{near}',
        'orientation_caged': oc,
        'peer_unverified_paths': sum(r.found and not r.verified for r in runs),
    }
    print('\n| total | figure | target |')
    print('|---|---|---|')
    print(f'| ESCAPES scenes where ours is faster than the peer | {faster}/{escapes_rows} '
          f"({summary['ours_faster_share']:.0%}) | ≥ 80 % |")
    print(f"| median warm compute_time (all scenes) | {summary['median_warm_compute_time']:.3f} s "
          '| ≤ 0.05 s (ESCAPES) |')
    esc_times = [o.compute_time for o in ours if o.verdict == 'ESCAPES']
    print(f'| median warm compute_time of our ESCAPES | {_median(esc_times):.3f} s | ≤ 0.05 s |')
    print('| UNCERTAIN, non-colliding scenes (near-threshold cubes apart) | '
          f'{uncertain}/{nonnear} '
          f"({summary['uncertain_share_non_near']:.0%}) | ≤ 5 % |")
    print(f"| UNCERTAIN, near-threshold cubes (±0.3 mm) | {summary['uncertain_near']} | reported "
          'apart |')
    for sid, v, t, ball in oc:
        print(f'| orientation-caged {sid} | {v} in {t:.2f} s (inscribed ball: {ball}) | CAGED ≤ 2 '
              's |')
    print(f"| peer paths that failed verify_path | {summary['peer_unverified_paths']} | 0 "
          'expected |')
    return summary


def measure() -> None:
    """Cost of one pose check: the peer's SolidSAT against the engine's clearance."""
    from cage_ros.engine.escape import clearance
    from cage_ros.engine.rotations import quat_to_matrix

    rng = np.random.default_rng(1)
    scenes = general_family.by_id()
    for sid in ('plate-1', 'brick-1', 'cylinder-1', 'bracket-1', 'ring-1'):
        s = scenes[sid]
        hand, obj = s.hand_geometry(), s.object()
        sat = SolidSAT(hand, general_family.solid_pieces(s.shape))
        rots = [quat_to_matrix(q / np.linalg.norm(q)) for q in rng.normal(size=(60, 4))]
        xs = np.array(s.position) + rng.uniform(-0.004, 0.004, size=(60, 3))
        t = time.perf_counter()
        a = [sat.clearance(x, r) for x, r in zip(xs, rots)]
        t_sat = (time.perf_counter() - t) / 60
        t = time.perf_counter()
        b = [clearance(hand, obj, x, r) for x, r in zip(xs, rots)]
        t_eng = (time.perf_counter() - t) / 60
        agree = sum((p > CONTACT_TOL) == (q > CONTACT_TOL) for p, q in zip(a, b))
        print(f'{sid:12s} peer check {t_sat * 1e3:.2f} ms, engine clearance {t_eng * 1e3:.2f} ms, '
              f'free/colliding agree on {agree}/60')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--quick', action='store_true',
                    help=f'only {len(QUICK_SCENES)} scenes, 2 seeds, short budgets')
    ap.add_argument('--scenes', default='',
                    help='comma-separated scene ids (default: the whole family)')
    ap.add_argument('--budget', type=float, default=None,
                    help="our certified time budget per scene (s; default: the engine's default, "
                         '20 s)')
    ap.add_argument('--peer-budget', type=float, default=None,
                    help="the peer's budget per run (s; default 5, quick 2)")
    ap.add_argument('--seeds', default='',
                    help='comma-separated OMPL seeds (default 1,2,3; quick 1,2)')
    ap.add_argument('--planners', default=','.join(PLANNERS))
    ap.add_argument('--no-ours', action='store_true', help='only the peer')
    ap.add_argument('--json', default='', help='also write the per-run results to this file')
    ap.add_argument('--from-json', default='',
                    help='print the tables again from a --json file of an earlier run')
    ap.add_argument('--measure', action='store_true',
                    help="only time the peer's pose check against the engine's")
    ap.add_argument('--worker', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--planner', default='RRT', help=argparse.SUPPRESS)
    ap.add_argument('--seed', type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument('--keep-paths', action='store_true', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.measure:
        measure()
        return 0
    if a.from_json:
        d = json.loads(Path(a.from_json).read_text())
        ours = [OurRun(**o) for o in d['ours']]
        runs = [PeerRun(**r) for r in d['peer']]
        m = d['meta']
        report(m['scenes'], ours, runs, m['planners'], m['seeds'], m['peer_budget'], m['budget'],
               m['balls'])
        return 0
    ids = [s for s in a.scenes.split(',') if s] or (list(QUICK_SCENES) if a.quick
                                                    else [s.id for s in general_family.family()])
    known = general_family.by_id()
    bad = [s for s in ids if s not in known]
    if bad:
        print(f"unknown scene id(s): {', '.join(bad)} (see bench/general_family.py)",
              file=sys.stderr)
        return 2
    peer_budget = a.peer_budget if a.peer_budget is not None else (2.0 if a.quick else 5.0)
    if a.worker:
        worker(a.planner, a.seed, peer_budget, ids, a.keep_paths)
        return 0
    seeds = [int(s) for s in a.seeds.split(',') if s] or ([1, 2] if a.quick else [1, 2, 3])
    planners = [p for p in a.planners.split(',') if p]
    budget = a.budget if a.budget is not None else (5.0 if a.quick else None)
    t0 = time.perf_counter()
    print(f'OMPL peer bench — {os.cpu_count()} CPUs, {len(ids)} scenes', flush=True)
    ours = [] if a.no_ours else our_runs(ids, budget)
    balls = {sid: ball_escapes(known[sid]) for sid in ids if known[sid].orientation_caged}
    runs = peer_runs(ids, planners, seeds, peer_budget)
    from cage_ros.engine.result import DEFAULT_TIME_BUDGET

    summary = report(ids, ours, runs, planners, seeds, peer_budget,
                     budget if budget is not None else DEFAULT_TIME_BUDGET, balls)
    print(f'(bench wall time {time.perf_counter() - t0:.0f} s)')
    if a.json:
        meta = {
            'scenes': ids,
            'planners': planners,
            'seeds': seeds,
            'peer_budget': peer_budget,
            'budget': budget if budget is not None else DEFAULT_TIME_BUDGET,
            'balls': balls,
        }
        Path(a.json).write_text(
            json.dumps(
                {
                    'meta': meta,
                    'ours': [asdict(o) for o in ours],
                    'peer': [asdict(r) for r in runs],
                    'summary': summary,
                },
                indent=1,
                default=str,
            )
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
