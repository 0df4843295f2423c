"""
Certified verdicts (see ``docs/method.md`` and the README's "Certified verdicts").

* **CAGED is proved** with an over-approximation of free space: a cell (voxel of edge
  ``h``, orientation cell of covering radius ``θ``) is marked blocked only when *every*
  configuration in it overlaps the hand.  Two such tests are used:

  1. *inscribed ball* (orientation-free): a voxel is blocked when all its eight corners
     lie within the object's inscribed radius ``r_in`` of one convex hand piece — the set
     of such points is convex, so then every position in the voxel puts a point of that
     piece inside the inscribed ball, whatever the orientation (:func:`ball_blocked`).
     This is tighter than testing the centre against ``r_in − h·√3/2``, and is run at
     finer voxels (on a box just around the hand) when it fails;
  2. *shrunken polytope* (per orientation, convex polytopes): a hand point ``p`` whose
     object-frame position ``a0 = R_iᵀ(p − x_c)`` lies in
     ``K = ∩_faces ∩_{n' within θ of n_k} {n'·a <= d_k − h·√3/2}`` stays inside the object
     for every configuration of the cell.  ``K`` is convex; it is replaced by a smaller
     polytope (the cap of directions is covered by a prism of directions), made invariant
     under the object's symmetry group;
  3. *refined inscribed ball* (:mod:`cage_ros.engine.refine`): where the coarse ball test's wall
     across a passage has holes, the voxels there are sub-divided (``m³`` cells of edge
     ``h/m``) and tested the same way; coarse and fine cells are linked exactly when the
     closed cells touch, so the refined patch's free border cells connect to the coarse
     free cells around it.

  Free cells are linked by 26-connectivity in position and Delaunay adjacency in
  orientation; if the start cell's component never reaches the box boundary the object
  cannot escape.
  Any box is sound for this: a component that does not touch the box's boundary is
  enclosed by blocked cells.
* **ESCAPES is proved** by a path from the start pose to a pose clear of the hand,
  checked as a continuous motion against the exact geometry
  (:func:`cage_ros.engine.escape.verify_path`).  The path is planned along a chain of cells of
  the nominal graph (or of the over-approximated one), with local refinement where it
  matters: legs re-planned on finer local voxels, orientations searched locally where a
  passage is narrow (:class:`cage_ros.engine.escape.EscapePlanner`).  The planner is a
  heuristic; the check is what the certificate rests on.
* Otherwise **UNCERTAIN**, after refining (finer voxels for the ball test, finer
  orientation grids) until a proof is found or the time budget is spent.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time

import numpy as np

from . import orientations
from .cobstacle import rasterize, VoxelGrid
from .connectivity import summarize
from .escape import EscapePlanner, Leg, PlanTimeout, verify_path
from .geometry import ConvexPiece, HandGeometry
from .layer_proof import layer_proof, ROOT_ORIENTATIONS
from .nominal import evaluate_all, slice_store
from .objects import ObjectShape
from .parallel import MIN_PARALLEL, worker_count
from .refine import REFINE_FACTORS, refined_ball_proof
from .result import CageResult, DEFAULT_TIME_BUDGET, Verdict
from .rotations import quat_to_matrix
from .sampling import EscapeSearch

#: directions on the ring that covers each face's cap of normals
RING_SIDES = 8
#: share of the time budget left that the sampling-based escape search gets first (after
#: the straight exit and the inscribed-ball tests), and again before each finer orientation
#: level; it also gets whatever is left before UNCERTAIN is answered
SAMPLING_FIRST_SHARE = 0.15
SAMPLING_LEVEL_SHARE = 0.25
#: at most this long (seconds) and this many poses the first time, so that the cell graph
#: that follows (seconds per level) is not held up on a caged object; the search with its
#: window poses finds most turning escapes within it (bench/ompl_peer.py)
SAMPLING_FIRST_CAP = 0.6
SAMPLING_FIRST_NODES = 1000
#: before the inscribed-ball test, a short probe: this share of the time left, at most the
#: cap (seconds) and the number of poses (most turning escapes need fewer; a slice that
#: ends on its pose count does the same work on a loaded machine)
SAMPLING_PROBE_SHARE = 0.1
SAMPLING_PROBE_CAP = 0.1
SAMPLING_PROBE_NODES = 150
#: the window-layer proof (boxes, :mod:`cage_ros.engine.layer_proof`) may take this share of
#: the time left; it runs on the ball test's grid at LAYER_LEVEL (voxels h / 2**LAYER_LEVEL)
LAYER_SHARE = 0.6
LAYER_LEVEL = 1
#: extra shrinking (m) of the shrunken polytope that absorbs rounding (of its constraint
#: rows and of the vertices qhull computes)
_SHRINK_ROUNDING = 1e-9


@dataclass
class Attempt:
    """One proof attempt, for the result's ``detail``."""

    test: str
    orientations: int
    voxel_size: float
    outcome: str

    def __str__(self) -> str:
        return (f'{self.test} @ {self.orientations} orientations, {self.voxel_size:g} m: '
                f'{self.outcome}')


def voxel_error(voxel_size: float) -> float:
    """Largest distance from a voxel's centre to a point of the voxel (metres)."""
    return voxel_size * math.sqrt(3.0) / 2.0


def shrunken_polytope(part: ConvexPiece, theta: float, eps: float, group) -> ConvexPiece | None:
    """
    Return a convex polytope inside ``K(θ, ε)`` for the convex part (see module docstring).

    Every point ``a`` of the result satisfies ``S·a + e ∈ part`` for every rotation ``S`` by
    at most ``theta`` (rad) and every ``|e| <= eps`` (metres).  ``None`` when nothing is left.
    """
    from scipy.spatial import HalfspaceIntersection

    if not theta < math.pi / 2:
        return None  # the prism cover of a cap of directions needs θ < 90°
    normals = part.face_normals
    offsets = part.support(normals) - eps - _SHRINK_ROUNDING
    if np.any(offsets <= 0):
        return None
    rows = []
    for n, d in zip(normals, offsets):
        for q in _cap_cover(n, theta):
            rows.append(np.append(q, -d))
    rows = np.array(rows)
    g = np.asarray(group, dtype=float).reshape(-1, 4)
    if len(g) > 1:  # make K invariant under the symmetry group: intersect its images
        mats = orientations.quat_to_matrix(g)
        rows = np.concatenate([np.concatenate([rows[:, :3] @ m.T, rows[:, 3:]],
                                              axis=1) for m in mats])
        rows = np.unique(np.round(rows, 12), axis=0)
    if np.any(rows[:, 3] >= 0):
        return None
    try:
        hs = HalfspaceIntersection(rows, np.zeros(3))
    except Exception:  # qhull: empty or degenerate
        return None
    pts = hs.intersections
    if len(pts) < 4 or not np.all(np.isfinite(pts)):
        return None
    return ConvexPiece.from_points(pts)


def _cap_cover(n: np.ndarray, theta: float, sides: int = RING_SIDES) -> np.ndarray:
    """
    Vectors whose convex hull contains every unit vector within ``theta`` of ``n``.

    The cap lies in the prism (regular polygon circumscribing the circle of radius
    ``sin θ``) × (heights ``cos θ`` … 1) along ``n``; its 2·sides corners are returned.
    """
    if theta <= 0:
        return n[None].copy()
    if not theta < math.pi / 2:
        raise ValueError('the cap cover needs theta < 90°')
    u = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 0.5:
        u = np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    rho = math.sin(theta) / math.cos(math.pi / sides)
    a = np.arange(sides) * (2 * math.pi / sides)
    ring = rho * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    return np.concatenate([ring + n, ring + math.cos(theta) * n])


#: radius reduction (m) that absorbs rounding in the ball test's distance comparisons
_BALL_ROUNDING = 1e-9


def ball_blocked(hand: HandGeometry, radius: float, grid: VoxelGrid) -> np.ndarray:
    """
    Voxels every point of which lies within ``radius`` of one hand piece or sphere.

    A voxel (a closed cube) lies in the convex set ``{x : d(x, P) <= radius}`` of a convex
    piece ``P`` iff its eight corners do, so the corners are tested.  Pieces
    under-approximate the hand, which only leaves more voxels free.
    """
    r = radius - _BALL_ROUNDING
    blocked = np.zeros(grid.shape, dtype=bool)
    if r <= 0:
        return blocked
    o, h = np.asarray(grid.origin), grid.voxel_size
    shape = np.asarray(grid.shape)

    def region(lo, hi):
        a = np.clip(np.floor((lo - o) / h).astype(int) - 1, 0, shape)
        b = np.clip(np.ceil((hi - o) / h).astype(int) + 1, 0, shape)
        if np.any(b <= a):
            return None
        return a, b

    def corners(a, b):
        axes = [o[k] + np.arange(a[k], b[k] + 1) * h for k in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
        return pts, tuple(int(b[k] - a[k] + 1) for k in range(3))

    def fill(a, b, inside):
        c = inside
        full = (c[:-1, :-1, :-1] & c[1:, :-1, :-1] & c[:-1, 1:, :-1] & c[:-1, :-1, 1:]
                & c[1:, 1:, :-1] & c[1:, :-1, 1:] & c[:-1, 1:, 1:] & c[1:, 1:, 1:])
        blocked[a[0]:b[0], a[1]:b[1], a[2]:b[2]] |= full

    if hand.pieces:  # the same corner test on exact distances, compiled (issue 14)
        from .geometry import piece_set

        piece_set(hand).raster(grid, r, r, 2, blocked)
    for s in hand.spheres:
        reg = region(s[:3] - s[3] - r, s[:3] + s[3] + r)
        if reg is None:
            continue
        pts, cshape = corners(*reg)
        fill(*reg, (np.linalg.norm(pts - s[:3], axis=1) <= s[3] + r).reshape(cshape))
    return blocked


def ball_grid(hand: HandGeometry, x0, h: float) -> VoxelGrid:
    """
    Return a box for the inscribed-ball test.

    The hand's bounding box (and the start) plus two voxels. Any box is sound for CAGED (a
    component that does not touch its boundary is enclosed); this one holds every pocket inside the
    hand.
    """
    lo, hi = hand.bounds()
    x0 = np.asarray(x0, float)
    lo = np.minimum(lo, x0) - 2 * h
    hi = np.maximum(hi, x0) + 2 * h
    n = tuple(int(v) for v in np.ceil((hi - lo) / h - 1e-9).astype(int))
    return VoxelGrid(tuple(float(v) for v in lo), float(h), n)


def ball_proof(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, start_voxel,
               want_voxels: bool = False, blocked: np.ndarray | None = None):
    """
    Orientation-free CAGED proof by the inscribed ball.

    A voxel is blocked when every position in it puts a hand point within the object's
    inscribed radius of the reference point (:func:`ball_blocked`), whatever the
    orientation.  Returns ``(proved, volume, free_components, note)``; the components are
    those of the over-approximated free space of the reference point.  With
    ``want_voxels`` a proof also returns the centres (K, 3) of the confining component.
    ``blocked``: :func:`ball_blocked` of this grid when already computed.
    """
    if obj.inradius <= 0:
        return False, 0.0, 0, 'the object has no inscribed ball about its reference point'
    if blocked is None:
        blocked = ball_blocked(hand, obj.inradius, vgrid)
    s = summarize(blocked)
    flat = np.array([np.ravel_multi_index(start_voxel, vgrid.shape)])
    if not s.is_free(flat)[0]:
        return False, 0.0, 0, 'start cell blocked (inconsistent: the start pose is free)'
    label = int(s.label_at(flat)[0])
    components = s.n_bounded + int(s.has_unbounded)
    if label < 0:
        return False, 0.0, components, 'the reference point can reach the boundary'
    voxels = s.bounded_index[s.bounded_label == label]
    count = len(voxels)
    if want_voxels:
        centres = vgrid.centre(np.stack(np.unravel_index(voxels, vgrid.shape), axis=1))
        return (True, count * vgrid.voxel_size ** 3, components,
                f'reference point confined to {count} voxels', centres)
    return (
        True,
        count * vgrid.voxel_size**3,
        components,
        f'reference point confined to {count} voxels',
    )


def polytope_proof(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced, start_voxel,
                   q0,
                   progress=None, deadline: float | None = None):
    """
    Per-orientation CAGED proof with the shrunken polytope.

    Returns ``(proved, volume, free_components, note, extra)`` (components of the linked
    over-approximated free space).  ``extra``: on a proof the centres (K, 3) of the
    confining voxels; when the over-approximated free space reaches the boundary,
    ``(slices, start label)`` to guide an escape search; otherwise ``None``.  The
    evaluation stops between batches of orientations once ``deadline`` (a
    ``time.perf_counter()`` value) has passed: then nothing is proved.
    """
    if obj.kind != 'box':
        return False, 0.0, 0, 'only for convex polytopes (boxes)', None
    k = shrunken_polytope(obj.parts[0], reduced.covering_radius, voxel_error(vgrid.voxel_size),
                          obj.symmetry)
    if k is None:
        return False, 0.0, 0, 'the shrunken polytope is empty', None
    shrunk = ObjectShape('shrunken', obj.dimensions, (k,), obj.circumradius, 0.0, obj.symmetry,
                         f'shrunken {obj.source}')
    store = slice_store(hand, shrunk, vgrid, reduced)

    def past_deadline():
        if deadline is not None and time.perf_counter() > deadline:
            raise PlanTimeout()

    try:
        store.ensure(range(len(store)), progress, check=past_deadline)
    except PlanTimeout:
        return (False, 0.0, 0, f'time budget spent ({store.evaluated} of {reduced.n} orientations '
                'evaluated)', None)
    graph, slices = evaluate_all(hand, shrunk, vgrid, reduced, progress, store=store)
    oi = int(reduced.nearest(q0[None])[0])
    s = slices[oi]
    flat = np.array([np.ravel_multi_index(start_voxel, vgrid.shape)])
    if not s.is_free(flat)[0]:
        return False, 0.0, 0, 'start cell blocked (inconsistent: the start pose is free)', None
    label = int(s.label_at(flat)[0])
    node = graph.node(oi, label)
    count = graph.component_count()
    if graph.same(node, graph.infinity):
        return (False, 0.0, count, 'the over-approximated free space reaches the boundary',
                (slices, label))
    members = graph.members(node)
    voxels = np.unique(np.concatenate([slices[i].bounded_index[slices[i].bounded_label == lab]
                                       for i, lab in members]))
    centres = vgrid.centre(np.stack(np.unravel_index(voxels, vgrid.shape), axis=1))
    return True, len(voxels) * vgrid.voxel_size ** 3, count, (
        f'bounded over {len({i for i, _ in members})} orientations, {len(voxels)} voxels'), centres


def _start_label(slices, vgrid: VoxelGrid, oi: int, start_voxel):
    """
    Label of the start cell in slice ``oi`` (a free neighbour's when its centre is blocked).

    ``None`` when it cannot be placed. -1 means the unbounded free space.
    """
    s = slices[oi]
    for v in [tuple(start_voxel)] + _neighbours(vgrid, start_voxel):
        flat = np.array([np.ravel_multi_index(v, vgrid.shape)])
        if s.is_free(flat)[0]:
            return int(s.label_at(flat)[0])
    return None


def _neighbours(vgrid: VoxelGrid, voxel):
    out = []
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            for c in (-1, 0, 1):
                v = (voxel[0] + a, voxel[1] + b, voxel[2] + c)
                if v != tuple(voxel) and all(0 <= v[k] < vgrid.shape[k] for k in range(3)):
                    out.append(v)
    return out


def certified_check(hand: HandGeometry, obj: ObjectShape, x0, q0, vgrid: VoxelGrid,
                    n_orientations: int, base: dict, t0: float, progress=None,
                    time_budget: float = DEFAULT_TIME_BUDGET) -> CageResult:
    """
    Prove CAGED or ESCAPES, refining until one proof holds or the budget is spent.

    Attempts, in order (each one is recorded in the result's ``detail``):

    1. a straight translation out of the hand at the start orientation (26 directions);
    2. a short probe of the sampling-based escape search (:mod:`cage_ros.engine.sampling`;
       at most :data:`SAMPLING_PROBE_CAP` s / :data:`SAMPLING_PROBE_NODES` poses);
    3. the inscribed-ball CAGED test at the query's voxel size (orientation-free, cheap),
       then with the voxels near the passages refined (:mod:`cage_ros.engine.refine`);
    4. the sampling search again, on the same tree (at most :data:`SAMPLING_FIRST_CAP` s /
       :data:`SAMPLING_FIRST_NODES` more poses);
    5. boxes whose reference point the ball test lets out: the window-layer CAGED test
       (:mod:`cage_ros.engine.layer_proof`: every pose with the reference point in the
       narrowest layer of the ball-free way out overlaps the hand), at the ball test's
       voxels of ``h/2``, for at most :data:`LAYER_SHARE` of the time left;
    6. spheres (orientation-free): an escape path planned directly, re-planned on finer
       local voxels where it fails, alternating with the ball test at finer voxels;
    7. other objects, per orientation grid (the requested one, then ×8 while the predicted
       cost fits the budget; the sampling search gets :data:`SAMPLING_LEVEL_SHARE` of the
       time left before each finer one): the nominal cell graph and an escape path along
       its chain (legs re-planned on finer local voxels, orientations searched locally
       around narrow passages); the ball test at finer voxels; the shrunken-polytope CAGED
       test (boxes), whose over-approximated chain also guides an escape search; a direct
       escape search from the start;
    8. the sampling search with whatever time is left, then UNCERTAIN.

    The start pose must already be proved collision-free by the exact test
    (:func:`cage_ros.engine.cobstacle.point_in_collision`; :func:`cage_ros.engine.query.check_cage`
    answers IN_COLLISION before calling this).

    ``base``: the result's grid fields (``orientation_samples``, ``voxel_size``, ``mode``,
    ``box_origin``, ``box_size``, ``covering_radius``; not changed).  ``time_budget``
    (seconds, counted from ``t0``) bounds the whole query: refinement stops when the next
    step is predicted not to fit, and planning gives up at the deadline.  The steps are the
    methods of :class:`CertifiedCheck`.
    """
    return CertifiedCheck(hand, obj, x0, q0, vgrid, n_orientations, base, t0, progress,
                          time_budget).run()


class _Proved(Exception):
    """Raised by a proof step with the certified (or final) result: ends the check."""

    def __init__(self, result: CageResult):
        super().__init__(result.detail)
        self.result = result


@dataclass
class _Level:
    """One orientation level of :meth:`CertifiedCheck.run`: its grid and what it predicts."""

    red: object  # the reduced orientation grid
    store: object  # its slice store (orientations evaluated lazily)
    oi: int  # the orientation nearest the start's
    predicted: float  # predicted seconds of the level's evaluation
    label: str  # 'nominal graph' (the first level) or 'refinement'
    fits: bool  # is the prediction within the time left
    until: float  # when the chain search must stop (perf_counter)
    start: float  # perf_counter when the level started
    plan_time: float = 0.0  # chain planning, without the orientations it evaluated


class CertifiedCheck:
    """
    One certified query (:func:`certified_check`).

    The attempts made so far, the deadline, the ball test's levels and cost, the counts for the
    result, and one method per proof step. :meth:`run` tries them in the documented order; a step
    that proves something raises :class:`_Proved` with the result.
    """

    def __init__(self, hand: HandGeometry, obj: ObjectShape, x0, q0, vgrid: VoxelGrid,
                 n_orientations: int, base: dict, t0: float, progress=None,
                 time_budget: float = DEFAULT_TIME_BUDGET):
        self.hand, self.obj, self.vgrid, self.progress = hand, obj, vgrid, progress
        self.x0 = np.asarray(x0, float)
        self.q0 = np.asarray(q0, float)
        self.n_orientations = n_orientations
        self.t0 = t0
        self.deadline = t0 + time_budget
        self.h = vgrid.voxel_size
        self.attempts: list[Attempt] = []
        #: the result's grid fields; orientation_samples and covering_radius are those of the
        #: orientation level the result speaks for (see :meth:`_level`)
        self.fields = dict(base)
        self.evaluated = 0  # orientations evaluated (the result's orientations_evaluated)
        self.count = 0  # free components (the result's free_components)
        self.direct_tried = False
        # the ball test: cost (s) at the level it was last timed; its rasters per level
        self.ball_cost: float | None = None
        self.ball_timed_level = 0
        self.rasters: dict[int, tuple] = {}  # ball test level -> (grid, blocked, seconds)
        self.ball_level = 1  # the next finer ball test of the orientation levels
        self.per_orientation: float | None = None  # seconds to evaluate one orientation
        self.search: EscapeSearch | None = None  # the sampling-based search (after straight())

    # ------------------------------------------------------------------ helpers

    def remaining(self) -> float:
        return self.deadline - time.perf_counter()

    def result(self, verdict, certified, volume=0.0, path=(), extra='') -> CageResult:
        tried = '; '.join(str(a) for a in self.attempts)
        detail = f'certified: {extra}' if certified else f'not proved: {tried}'
        if certified and len(self.attempts) > 1:
            detail += f' (tried: {tried})'
        return CageResult(verdict, certified, self.count, volume,
                          orientations_evaluated=self.evaluated,
                          compute_time=time.perf_counter() - self.t0, detail=detail,
                          escape_path=[(np.asarray(p, float), np.asarray(q, float)) for p,
                                       q in path],
                          **self.fields)

    def escaped(self, path, extra: str):
        raise _Proved(self.result(Verdict.ESCAPES, True, path=path, extra=extra))

    def planner(self, theta, max_refine=3, until=None):
        return EscapePlanner(self.hand, self.obj, self.x0, self.q0, self.h, theta,
                             self.deadline if until is None else until, max_refine=max_refine)

    def plan(self, run):
        """``run()`` → ``(path, note, stats)``; the path only when the final check proves it."""
        try:
            path, note, stats = run()
        except PlanTimeout:
            return None, 'time budget spent while planning'
        if path is not None:
            ok, why = verify_path(self.hand, self.obj, path, start=(self.x0, self.q0))
            if not ok:  # the planner checks as it goes; this is the final, independent pass
                return None, f'planned path rejected by the final check: {why}'
            return path, (f'path of {len(path)} poses checked as a continuous motion'
                          + (f' ({stats})' if stats else ''))
        return None, note + (f' ({stats})' if stats else '')

    def chain_planner(self, red, oi, slices, label, ensure=None, until=None):
        """
        Return a :meth:`plan` job.

        An escape path along a chain of free cells of ``slices`` (planning stops at ``until``,
        default the query's deadline).
        """
        def run():
            pl = self.planner(red.covering_radius, until=until)
            path, note = pl.plan_chain(slices, red, self.vgrid, oi, label, ensure=ensure)
            return path, note, pl.stats.summary() if pl.stats.legs else ''
        return run

    # ------------------------------------------------------------------ proof steps

    def straight(self) -> None:
        """
        Try the cheapest escape.

        One straight translation out of the hand at the start orientation.
        """
        path, note = self.plan(lambda: (self.planner(0.0).straight_exit(),
                                        'no straight translation out is free', ''))
        if path is not None:
            self.escaped(path, f'a straight translation out of the hand: {note}')
        self.attempts.append(Attempt('straight escape (26 directions)', 1, self.h, note))

    def sampling(self, share: float, cap: float = math.inf, more_nodes: int | None = None) -> None:
        """
        Grow the sampling-based search for a share of the time left.

        Grow the sampling-based search (one tree for the whole query) for ``share`` of
        the time left (at most ``cap`` seconds) or by ``more_nodes`` poses, whichever comes
        first; proved when it found a path that the final check proves.
        """
        search = self.search
        if search is None or self.remaining() <= 0:
            return
        until = time.perf_counter() + min(share * self.remaining(), cap)
        nodes = None if more_nodes is None else search.tree.n + more_nodes
        path, note = self.plan(lambda: (search.run(until, nodes), 'no path found yet', ''))
        note = f'{note} ({search.stats.summary()})'
        self.attempts.append(Attempt('sampling-based escape search', 1, self.h, note))
        if path is not None:
            self.escaped(path, note)

    def ball(self, level: int) -> bool:
        """Run the ball test at voxel h/2^level; False when skipped (predicted not to fit)."""
        hand, obj, fine = self.hand, self.obj, self.h / 2 ** level
        if self.ball_cost is not None:
            predicted = self.ball_cost * 8 ** (level - self.ball_timed_level)
            if predicted > self.remaining():
                self.attempts.append(Attempt('inscribed ball', 1, fine,
                                             f'skipped: predicted {predicted:.1f} s exceeds the '
                                             'budget left'))
                return False
        t_ball = time.perf_counter()
        earlier = self.rasters[level][2] if level in self.rasters else 0.0  # computed before
        grid, blocked = self.raster(level)
        out = ball_proof(hand, obj, grid, grid.index_of(self.x0), want_voxels=True,
                         blocked=blocked)
        proved, volume, count, note = out[:4]
        self.ball_cost, self.ball_timed_level = time.perf_counter() - t_ball + earlier, level
        if obj.is_sphere and count:
            self.count = count  # for a sphere this is its (over-approximated) free space
        self.attempts.append(Attempt('inscribed ball', 1, fine, note))
        if proved:
            self.count = count
            res = self.result(Verdict.CAGED, True, volume,
                              extra=f'inscribed-ball test at {fine:g} m voxels: {note}')
            res.caged_voxels = _on_lattice(out[4], self.vgrid)
            raise _Proved(res)
        return True

    def raster(self, level: int):
        """
        Return the ball test's ``(grid, blocked)`` at voxel h/2^level, computed once per query.

        ``blocked`` is None for an object without an inscribed ball.
        """
        hit = self.rasters.get(level)
        if hit is None:
            t = time.perf_counter()
            grid = ball_grid(self.hand, self.x0, self.h / 2 ** level)
            blocked = None
            if self.obj.inradius > 0:
                blocked = ball_blocked(self.hand, self.obj.inradius, grid)
            hit = self.rasters[level] = (grid, blocked, time.perf_counter() - t)
        return hit[:2]

    def window_layer(self) -> None:
        """Run the window-layer CAGED test (boxes whose reference point the ball test lets out)."""
        if self.obj.kind != 'box' or self.obj.inradius <= 0 or self.remaining() <= 0:
            return
        grid, blocked = self.raster(LAYER_LEVEL)
        until = time.perf_counter() + LAYER_SHARE * self.remaining()
        out = layer_proof(self.hand, self.obj, self.x0, grid, blocked, until)
        self.attempts.append(Attempt('window layer', ROOT_ORIENTATIONS, grid.voxel_size, out.note))
        if out.proved:
            layer = np.zeros(blocked.shape, bool)
            layer[tuple(out.layer_voxels.T)] = True
            s = summarize(blocked | layer)
            self.count = s.n_bounded + int(s.has_unbounded)
            res = self.result(Verdict.CAGED, True, len(out.inside) * grid.voxel_size ** 3,
                              extra=f'window-layer test at {grid.voxel_size:g} m voxels: '
                                    f'{out.note}')
            res.caged_voxels = _on_lattice(out.inside, self.vgrid)
            raise _Proved(res)

    def refined_ball(self) -> None:
        """Run the ball test with the voxels near the passages sub-divided (``refine``)."""
        if 0 not in self.rasters or self.ball_cost is None:
            return  # the query-voxel ball test has not run
        (grid, blocked), h = self.raster(0), self.h
        if blocked is None:
            return
        for factor in REFINE_FACTORS:
            predicted = self.ball_cost * factor ** 2
            if predicted > self.remaining():
                self.attempts.append(Attempt('refined inscribed ball', 1, h / factor,
                                             f'skipped: predicted {predicted:.1f} s exceeds the '
                                             'budget left'))
                return
            out = refined_ball_proof(self.hand, self.obj.inradius, grid, blocked, self.x0, factor,
                                     deadline=self.deadline)
            self.attempts.append(Attempt('refined inscribed ball', 1, h / factor, out.note))
            if out.proved:
                self.count = out.components
                res = self.result(Verdict.CAGED, True, out.volume,
                                  extra='inscribed-ball test, voxels near the passages refined '
                                        'to '
                                        f'{h / factor:g} m: {out.note}')
                res.caged_voxels = _on_lattice(out.caged_centres, self.vgrid)
                raise _Proved(res)
            if out.patch_voxels == 0:
                return  # nothing to refine (or refinement cannot close the passage)

    def direct(self, theta, samples) -> None:
        """One leg from the start to the outside, orientation searched near the start's."""
        def run():
            pl = self.planner(theta)
            path, note = _direct_escape(pl, self.vgrid)
            return path, note, pl.stats.summary() if pl.stats.legs else ''

        path, dnote = self.plan(run)
        self.attempts.append(Attempt('direct escape (orientation search from the start)', samples,
                                     self.h, dnote))
        if path is not None:
            self.escaped(path, dnote)

    def direct_once(self, red) -> None:
        """Run the direct escape search, the first time it is asked for while time is left."""
        if self.direct_tried or self.remaining() <= 0:
            return
        self.direct_tried = True
        self.direct(red.covering_radius, red.samples_represented)

    def orientation_free(self) -> CageResult:
        """
        Spheres and fully symmetric objects.

        Escape paths on finer local voxels, alternating with the ball test at finer voxels.
        """
        for k in range(1, 5):
            if self.remaining() <= 0:
                break

            def run(k=k):
                pl = self.planner(0.0, max_refine=k)
                path, note = _direct_escape(pl, self.vgrid)
                return path, note, pl.stats.summary()

            path, note = self.plan(run)
            self.attempts.append(Attempt('escape path', 1, self.h / 2 ** k, note))
            if path is not None:
                self.escaped(path, note)
            if not self.ball(k):
                break
        return self.result(Verdict.UNCERTAIN, False)

    # ------------------------------------------------------------------ orientation levels

    def _level(self, n: int) -> _Level:
        """
        Set up the orientation level of ``n`` samples.

        Its grid, and whether its evaluation is predicted to fit (timing one orientation on the
        first level).
        """
        obj, hand, vgrid = self.obj, self.hand, self.vgrid
        t_reduce = time.perf_counter()
        red = orientations.reduce(orientations.grid(n), obj.symmetry)
        passes = 2 if obj.kind == 'box' else 1
        level_start = time.perf_counter()
        store = slice_store(hand, obj, vgrid, red)
        oi = int(red.nearest(self.q0[None])[0])
        if self.per_orientation is None:
            # the first level: time one orientation to predict the nominal evaluation
            t_one = time.perf_counter()
            if store.slices[oi] is None:
                store.ensure([oi], self.progress)
            else:
                summarize(rasterize(hand, obj, quat_to_matrix(self.q0), vgrid))
            self.per_orientation = (time.perf_counter() - t_one) / max(1, min(worker_count(), 4))
            predicted = self.per_orientation * red.n
            label = 'nominal graph'
        else:
            predicted = self.per_orientation * red.n * passes + (time.perf_counter() - t_reduce)
            label = 'refinement'
        fits = predicted <= self.remaining()
        # The chain search evaluates orientations lazily: only those its breadth-first
        # search reaches (all of them only when the start's component is bounded).  When
        # the whole level is predicted not to fit, it gets a third of the time left (the
        # rest is for the finer ball tests, which may prove CAGED instead).
        until = self.deadline if fits else time.perf_counter() + self.remaining() / 3
        return _Level(red, store, oi, predicted, label, fits, until, level_start)

    def chain_escape(self, lv: _Level, start_voxel) -> None:
        """
        Look for an escape path along the chain of the level's cell graph.

        Orientations are evaluated lazily until ``lv.until``.
        """
        store, red, oi, until = lv.store, lv.red, lv.oi, lv.until

        def past_until():
            if time.perf_counter() > until:
                raise PlanTimeout()

        def batch_size():  # what fits before `until`, at least one parallel batch
            rate = max(self.per_orientation, store.seconds_per_orientation or 0.0, 1e-4)
            smallest = MIN_PARALLEL if worker_count() > 1 else 1
            return min(store.BATCH, max(smallest, int((until - time.perf_counter()) / rate)))

        def ensure(idx):
            store.ensure(idx, self.progress, check=past_until, batch_size=batch_size)

        eval_start = store.eval_seconds
        store.ensure([oi], self.progress)
        label = _start_label(store, self.vgrid, oi, start_voxel)
        if label is None:
            self.attempts.append(Attempt('escape path', red.samples_represented, self.h,
                                         'the start cell cannot be placed at this resolution'))
            return
        t_plan = time.perf_counter()
        path, note = self.plan(self.chain_planner(red, oi, store, label, ensure, until))
        # planning time without the orientations the search evaluated on the way
        lv.plan_time = time.perf_counter() - t_plan - (store.eval_seconds - eval_start)
        self.attempts.append(Attempt('escape path', red.samples_represented, self.h,
                                     f'{note} ({store.evaluated} of {red.n} orientations '
                                     'evaluated)'))
        if path is not None:
            self.evaluated += store.evaluated
            self.count = store.partial_graph().component_count()
            self.escaped(path, note)

    def finer_balls(self) -> None:
        """Ball tests at ever finer voxels while they fit."""
        while self.remaining() > 0:
            if not self.ball(self.ball_level):
                break
            self.ball_level += 1

    def polytope(self, lv: _Level, start_voxel, nominal_cost: float) -> tuple[float, bool]:
        """
        Run the shrunken-polytope CAGED test (boxes).

        And look for an escape path along its over-approximated chain; ``(cost, ran)``.
        """
        red = lv.red
        if nominal_cost > self.remaining():
            self.attempts.append(Attempt('shrunken polytope', red.samples_represented, self.h,
                                         f'skipped: predicted {nominal_cost:.0f} s exceeds the '
                                         'budget left'))
            return 0.0, False
        t_poly = time.perf_counter()
        ok, volume, pcount, pnote, guide = polytope_proof(self.hand, self.obj, self.vgrid, red,
                                                          start_voxel, self.q0, self.progress,
                                                          deadline=self.deadline)
        cost = time.perf_counter() - t_poly
        self.evaluated += red.n
        self.attempts.append(Attempt('shrunken polytope', red.samples_represented, self.h, pnote))
        if ok:
            self.count = pcount
            res = self.result(Verdict.CAGED, True, volume,
                              extra=f'shrunken-polytope test: {pnote}')
            res.caged_voxels = guide  # on a proof, the last item holds the region's voxels
            raise _Proved(res)
        if guide is not None and self.remaining() > 0:
            gslices, glabel = guide
            path, gnote = self.plan(self.chain_planner(red, lv.oi, gslices, glabel))
            self.attempts.append(Attempt('escape path along the over-approximated chain',
                                         red.samples_represented, self.h, gnote))
            if path is not None:
                self.escaped(path, gnote)
        return cost, True

    def level(self, n: int) -> bool:
        """All proof steps of one orientation level; False when no finer level is to follow."""
        lv = self._level(n)
        red, store = lv.red, lv.store
        previous = dict(self.fields)
        self.fields.update(orientation_samples=int(red.samples_represented),
                           covering_radius=float(red.covering_radius))
        start_voxel = self.vgrid.index_of(self.x0)
        self.chain_escape(lv, start_voxel)
        # the rest of the level must still fit (the chain search may have used the time)
        missing = len(store) - store.evaluated
        rest = missing * max(self.per_orientation, store.seconds_per_orientation or 0.0)
        fits, predicted = lv.fits, lv.predicted
        if fits and rest > self.remaining():
            fits, predicted = False, rest
        if not fits or self.remaining() <= 0:
            # the result speaks for the orientations evaluated so far
            self.evaluated += store.evaluated
            self.count = max(self.count, store.partial_graph().component_count())
            self.fields = previous
        if not fits:
            self.attempts.append(Attempt(lv.label, red.samples_represented, self.h,
                                         f'skipped: predicted {predicted:.0f} s exceeds the '
                                         f'{max(self.remaining(), 0):.0f} s left of the budget'))
            self.direct_once(red)
            self.finer_balls()
            return False
        if self.remaining() <= 0:
            return False
        graph, _slices = evaluate_all(self.hand, self.obj, self.vgrid, red, self.progress,
                                      store=store)  # the rest
        self.evaluated += red.n
        self.count = graph.component_count()
        # the level's evaluation and linking (lazy or not), without the chain planning
        nominal_cost = time.perf_counter() - lv.start - lv.plan_time
        if self.remaining() <= 0:
            return False
        self.ball_level += int(self.ball(self.ball_level))
        if self.remaining() <= 0:
            return False
        poly_cost, poly_ran = (self.polytope(lv, start_voxel,
                                             nominal_cost) if self.obj.kind == 'box'
                               else (0.0, False))
        # cost of evaluating one orientation (both passes), for predicting the next level
        self.per_orientation = (nominal_cost + poly_cost) / (red.n * (1 + int(poly_ran)))
        self.direct_once(red)
        if self.remaining() > 0:
            self.ball_level += int(self.ball(self.ball_level))
        return True

    # ------------------------------------------------------------------ the order

    def run(self) -> CageResult:
        """Return the proof steps in the documented order (:func:`certified_check`)."""
        try:
            return self._steps()
        except _Proved as proved:
            return proved.result

    def _steps(self) -> CageResult:
        self.straight()
        # check_cage proved the start collision-free by the exact test before calling this
        if not self.obj.is_sphere:
            self.search = EscapeSearch(self.hand, self.obj, self.x0, self.q0, self.deadline,
                                       start_free=True)
        # a short probe of the search first: most turning escapes take it a few tens of ms,
        # less than the ball test; the tree is kept and grown again below
        self.sampling(SAMPLING_PROBE_SHARE, SAMPLING_PROBE_CAP, SAMPLING_PROBE_NODES)
        self.ball(0)
        self.refined_ball()
        self.sampling(SAMPLING_FIRST_SHARE, SAMPLING_FIRST_CAP, SAMPLING_FIRST_NODES)
        self.window_layer()
        if self.obj.is_sphere or (isinstance(self.obj.symmetry,
                                             str) and self.obj.symmetry == 'full'):
            return self.orientation_free()
        for i, n in enumerate(s for s in orientations.VALID_SIZES if s >= self.n_orientations):
            if self.remaining() <= 0:
                break
            if i:  # between orientation levels, the search gets its share again
                self.sampling(SAMPLING_LEVEL_SHARE)
            if not self.level(n):
                break
        self.sampling(1.0)  # whatever time is left
        return self.result(Verdict.UNCERTAIN, False)


def _on_lattice(centres: np.ndarray, vgrid: VoxelGrid) -> np.ndarray:
    """
    Centres of the voxels of ``vgrid``'s lattice that hold any of ``centres``.

    (for drawing a region found on a finer grid with the query's voxel size).
    """
    o, h = np.asarray(vgrid.origin), vgrid.voxel_size
    idx = np.unique(np.floor((np.asarray(centres) - o) / h).astype(np.int64), axis=0)
    return o + (idx + 0.5) * h


def _direct_escape(pl, vgrid: VoxelGrid):
    """One leg from the start to the outside at an orientation searched near the start's."""
    trivial = pl.trivial_exit()
    if trivial is not None:
        return trivial, ''
    lo = np.asarray(vgrid.origin)
    hi = lo + np.asarray(vgrid.shape) * vgrid.voxel_size
    leg = Leg(pl.x0.copy(), None, lo, hi)
    res = pl.run_leg(pl.q0, pl.q0, leg, optimise=True)
    if res is None:
        return None, 'no checked path'
    return [(pl.x0.copy(), pl.q0.copy())] + res[1], ''
