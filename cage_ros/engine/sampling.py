"""
A sampling-based escape search in the object's 6-D configuration space (no ROS here).

:class:`EscapeSearch` grows a rapidly-exploring random tree (RRT, LaValle 1998) of object
poses from the start pose.  Its edges are exactly the motions that
:func:`cage_ros.engine.escape.verify_path` proves: a rotation in place (slerp about the reference
point) and a straight translation, in either order (rotation first is tried first).  Each
edge is proved free while the tree grows — the rotation by the clearance-bisection proof
(:func:`cage_ros.engine.clearance.motion_is_free`), the translation by the exact Cyrus–Beck clip
against the C-obstacle half-spaces — with the compiled kernels of :mod:`cage_ros.engine.clearance`,
so a branch of the tree *is* a checked motion.  From every new pose a few straight
translations out of the hand are tried (the direction away from the hand's centre and
random ones in that half-space); the first one that is free ends the search.  The branch
found is then shortened greedily (direct motions between farther nodes, each checked the
same way), within the time the search took.

The search is a heuristic: it can only find escapes, never prove a cage, and the caller
still re-checks the path it returns with :func:`~cage_ros.engine.escape.verify_path` (the
certificate rests on that check alone).  It is seeded, so a query is reproducible.

Steering: the metric between poses is ``|Δx| + ρ·φ`` (metres), ``ρ`` the object's reach
radius and ``φ`` the rotation angle, i.e. a bound on how far any point of the object moves.
Each extension moves at most :attr:`EscapeSearch.step` along it and repeats toward the same
sample while the edges stay free (the greedy "connect" of RRT-Connect, Kuffner & LaValle
2000).  Samples: uniform positions in the hand's bounding box grown by the object's
circumradius, uniform orientations; 30 % are drawn near a random node of the tree (within a
few steps), half of them at the node's own orientation (a translation only): narrow
passages that uniform samples miss, and an orientation that fits a passage is kept.
*Window poses* (after :data:`WINDOW_AFTER_NODES` poses without an exit,
:data:`WINDOW_SHARE` of the samples): the hand's widest straight ways out from the start
(:func:`hand_windows`: rays in 96 directions, the room along each to a point cloud of the
hand), the object turned to present its thinnest side across the window's narrow way and its
longest along the way out (:func:`window_orientations`), then moved to the most room along
that line (:meth:`EscapeSearch._retract`, a hill-climb of the compiled clearance); a sample
is such a pose backed off into the hand along its way out, which is the first exit tried
from the poses it adds.  Face-on escapes through a gap barely wider than the object (cubes
within 0.02 mm of the paper hand's critical 16.619 mm) are found this way; uniform
orientations almost never hit them.  None of this is part of a proof: every edge is still
checked, and the path re-checked by ``verify_path``.
(On 37 scenes, keeping the orientation in half of the near samples found 35 within 3 s,
median 0.021 s; never keeping it found 33, median 0.051 s.)  (Measured on 36 plate,
rod and brick scenes in perturbed paper hands: a step of 0.15 ρ with 4 exits per pose found
all 36, median 0.04 s; a bidirectional variant with a goal forest outside the hand, step
halving, 0.08 ρ / 0.22 ρ steps and 2 or 8 exits per pose were each slower or found fewer.)
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time

import numpy as np

from .clearance import CONTACT_TOL, kernel, motion_is_free
from .cobstacle import point_in_collision
from .escape import normalize, reach_radius
from .geometry import HandGeometry
from .objects import ObjectShape
from .rotations import (
    matrix_to_quat,
    quat_multiply,
    quat_to_matrix,
    random_quaternions,
    rotvec_quat,
    slerp_many,
)

#: most evaluations spent proving one rotation edge (an edge that needs more is dropped)
_EDGE_EVALS = 400
#: straight exits tried from each new pose
_EXITS_PER_NODE = 4
#: share of samples drawn near a random node of the tree, and the share of those that keep
#: the node's orientation (a translation only: an orientation that fits a passage is kept)
NEAR_SHARE = 0.3
KEEP_ORIENTATION_SHARE = 0.5
#: the search looks for the hand's windows once this many poses found no exit, and then
#: draws this share of its samples at window poses (see :func:`hand_windows`)
WINDOW_AFTER_NODES = 60
WINDOW_SHARE = 0.15
#: windows kept (the widest, at least this far apart in direction, rad)
WINDOW_COUNT = 8
WINDOW_SEPARATION = math.radians(12.0)


@dataclass
class SearchStats:
    """What one search did, for the result's ``detail``."""

    nodes: int = 0
    samples: int = 0
    edges_rejected: int = 0
    exits_tried: int = 0
    seconds: float = 0.0
    windows: int = 0

    def summary(self) -> str:
        return (f'sampling-based search: {self.nodes} poses in the tree, {self.samples} samples, '
                f'{self.exits_tried} straight exits tried, {self.windows} window poses used, '
                f'{self.seconds:.3f} s')


#: edge kinds: how the motion from a node's parent to the node goes
ROTATE_FIRST, TRANSLATE_FIRST = 0, 1


class _Tree:
    """Poses with parent links; ``kind[i]`` says how the edge parent → i moves."""

    def __init__(self, capacity: int):
        self.xs = np.empty((capacity, 3))
        self.qs = np.empty((capacity, 4))
        self.parent = np.empty(capacity, dtype=np.int64)
        self.kind = np.empty(capacity, dtype=np.int8)
        self.n = 0

    def add(self, x, q, parent: int, kind: int = ROTATE_FIRST) -> int:
        i = self.n
        self.xs[i], self.qs[i], self.parent[i], self.kind[i] = x, q, parent, kind
        self.n += 1
        return i

    def nearest(self, x, q, rho: float) -> int:
        dot = np.abs(self.qs[:self.n] @ q)
        d = np.linalg.norm(self.xs[:self.n] - x,
                           axis=1) + rho * 2.0 * np.arccos(np.minimum(dot, 1.0))
        return int(np.argmin(d))

    def branch(self, i: int) -> list[int]:
        """Node indices from the root to ``i``."""
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parent[i])
        return out[::-1]


def _angle(qa, qb) -> float:
    """
    Rotation angle (rad) between unit quaternions (x, y, z, w), robust near zero.

    The formula of :func:`cage_ros.engine.rotations.rotation_angle` in scalar arithmetic (this is
    on the hot path).
    """
    ax, ay, az, aw = (float(v) for v in qa)
    bx, by, bz, bw = (float(v) for v in qb)
    # the vector part of conj(a)·b
    vx = aw * bx - bw * ax - (ay * bz - az * by)
    vy = aw * by - bw * ay - (az * bx - ax * bz)
    vz = aw * bz - bw * az - (ax * by - ay * bx)
    w = abs(ax * bx + ay * by + az * bz + aw * bw)
    return 2.0 * math.atan2(math.sqrt(vx * vx + vy * vy + vz * vz), w)


# ---------------------------------------------------------------------- the hand's windows

def _fibonacci_directions(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def hand_cloud(hand: HandGeometry, spacing: float, limit: int = 4000) -> np.ndarray:
    """
    Points (N, 3) on the hand's pieces and spheres at about ``spacing`` metres.

    Vertices and points along edges (a cheap stand-in for the hand in :func:`hand_windows`; it is
    guidance only, never part of a proof).
    """
    pts = []
    for piece in hand.pieces:
        v = piece.vertices
        pts.append(v)
        if len(v) == 2:
            pairs = [(v[0], v[1])]
        else:
            c = v.mean(axis=0)
            pts.append(c[None])
            pairs = [(c, w) for w in v]  # spokes: the piece's inside, roughly
        for a, b in pairs:
            n = int(min(64, math.ceil(float(np.linalg.norm(b - a)) / spacing)))
            if n > 1:
                t = np.linspace(0.0, 1.0, n + 1)[1:-1, None]
                pts.append(a + t * (b - a))
    for sph in hand.spheres:
        pts.append(sph[None, :3] + sph[3] * _fibonacci_directions(24))
    cloud = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(cloud) > limit:
        cloud = cloud[np.linspace(0, len(cloud) - 1, limit).astype(np.int64)]
    return cloud


def _cloud_distance(points: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """Distance from each point (P, 3) to the nearest cloud point, in chunks."""
    out = np.empty(len(points))
    step = max(1, 2_000_000 // max(1, len(cloud)))
    c2 = np.einsum('ij,ij->i', cloud, cloud)
    for a in range(0, len(points), step):
        p = points[a:a + step]
        d2 = np.einsum('ij,ij->i', p, p)[:, None] - 2.0 * p @ cloud.T + c2[None, :]
        out[a:a + step] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


@dataclass(frozen=True)
class Window:
    """
    A way out between the hand's pieces, seen from ``origin``.

    The ray ``origin + t·d`` passes the hand with the most room at ``point`` (``room``: distance to
    the hand cloud there, metres); ``narrow`` (⊥ d) points across the window's narrow way.
    """

    origin: np.ndarray
    direction: np.ndarray
    point: np.ndarray
    room: float
    narrow: np.ndarray


def hand_windows(hand: HandGeometry, origins, reach: float, count: int = WINDOW_COUNT,
                 directions: int = 96, spacing: float | None = None) -> list[Window]:
    """
    Return the widest straight ways out of the hand from ``origins``.

    For rays in many directions, the narrowest room along the ray (distance from the ray's points
    to the hand cloud) until it leaves the hand's box grown by ``reach``; the ``count`` rays with
    the most room, at least :data:`WINDOW_SEPARATION` apart, each refined by a few local
    perturbations. Guidance for the search only (approximate distances).
    """
    lo, hi = hand.bounds()
    size = float(np.linalg.norm(hi - lo))
    spacing = spacing or max(size / 36.0, 1e-4)
    cloud = hand_cloud(hand, spacing)
    if len(cloud) == 0:
        return []
    out_r = size / 2 + reach
    centre = (lo + hi) / 2
    samples = np.linspace(0.0, 1.0, 20)

    def bottleneck(o, dirs):
        """
        (room, point) of each ray from ``o``.

        The smallest distance along the part of the ray inside the sphere around the hand.
        """
        oc = o - centre
        b = dirs @ oc
        t_end = -b + np.sqrt(np.maximum(b * b - oc @ oc + out_r * out_r, 0.0))
        pts = o[None, None, :] + (samples[None, :, None] * t_end[:, None, None]) * dirs[:, None, :]
        d = _cloud_distance(pts.reshape(-1, 3), cloud).reshape(len(dirs), len(samples))
        k = np.argmin(d, axis=1)
        return d[np.arange(len(dirs)), k], pts[np.arange(len(dirs)), k]

    found: list[Window] = []
    rng = np.random.default_rng(7)
    for o in (np.asarray(v, float) for v in origins):
        dirs = _fibonacci_directions(directions)
        room, _ = bottleneck(o, dirs)
        order = np.argsort(-room)
        picked: list[np.ndarray] = []
        for i in order:
            if len(picked) >= count or room[i] <= 0:
                break
            if any(float(dirs[i] @ p) > math.cos(WINDOW_SEPARATION) for p in picked):
                continue
            picked.append(dirs[i])
        for d in picked:  # refine: perturb the direction, keep the roomiest
            best_d = d
            best_room, best_pt = bottleneck(o, d[None])
            spread = 0.1
            for _ in range(2):
                cand = best_d + rng.normal(scale=spread, size=(8, 3))
                cand /= np.linalg.norm(cand, axis=1, keepdims=True)
                r, p = bottleneck(o, cand)
                j = int(np.argmax(r))
                if r[j] > best_room[0]:
                    best_d, best_room, best_pt = cand[j], r[j:j + 1], p[j:j + 1]
                spread *= 0.5
            pt = best_pt[0]
            # the narrow way: toward the nearest hand point, across the ray
            near = cloud[int(np.argmin(np.linalg.norm(cloud - pt, axis=1)))]
            across = (pt - near) - ((pt - near) @ best_d) * best_d
            norm = float(np.linalg.norm(across))
            if norm <= 1e-12:
                continue
            narrow = across / norm
            found.append(Window(o, best_d, pt, float(best_room[0]), narrow))
    return found


def window_orientations(obj: ObjectShape, window: Window) -> list[np.ndarray]:
    """
    Return the orientations that fit the object through a window.

    Orientations (unit quaternions) that present the object's smallest extent across the
    window's narrow way and its largest one along the way out, or its middle one.
    """
    pts = np.concatenate([p.vertices for p in obj.parts]) if obj.parts else np.zeros((1, 3))
    ext = pts.max(axis=0) - pts.min(axis=0)
    a_min, a_mid, a_max = (int(i) for i in np.argsort(ext, kind='stable'))
    d, n = window.direction, window.narrow
    w = np.cross(d, n)
    out = []
    for along, wide in ((a_max, a_mid), (a_mid, a_max)):
        m = np.zeros((3, 3))  # columns: world images of the object's axes
        m[:, a_min], m[:, wide], m[:, along] = n, w, d
        if np.linalg.det(m) < 0:
            m[:, wide] = -w
        out.append(matrix_to_quat(m))
    return out


class EscapeSearch:
    """
    A random tree of checked motions from ``(x0, q0)`` to outside the hand.

    Grown with RRT-Connect's greedy extension (see the module docstring). ``deadline`` is a
    ``time.perf_counter()`` value; ``seed`` fixes the samples.  Polytope objects only (a sphere's
    escape needs no rotation).
    """

    def __init__(self, hand: HandGeometry, obj: ObjectShape, x0, q0, deadline: float,
                 seed: int = 0, max_nodes: int = 20_000, start_free: bool = False):
        if obj.is_sphere:
            raise ValueError('the sampling-based search is for objects that turn, not spheres')
        self.hand, self.obj = hand, obj
        self.kernel = kernel(hand, obj)
        self.x0 = np.asarray(x0, dtype=float).copy()
        self.q0 = normalize(q0)
        self.deadline = deadline
        self.rng = np.random.default_rng(seed)
        self.max_nodes = max_nodes
        self.rho = reach_radius(obj)
        lo, hi = hand.bounds()
        self.hand_lo, self.hand_hi = lo, hi
        self.centre = (lo + hi) / 2
        self.sample_lo = lo - obj.circumradius
        self.sample_hi = hi + obj.circumradius
        # one extension moves no object point farther than this (metres)
        self.step = max(0.15 * self.rho, 1e-4)
        # a straight exit ends on the sphere around the hand's box that clears it
        self.exit_radius = (float(np.linalg.norm(hi - lo)) / 2 + self.rho
                            + hand.under_approximation + 1e-4)
        self.stats = SearchStats()
        # True when the caller has already proved the start collision-free by the exact
        # test (cobstacle.point_in_collision), as check_cage does: it is not repeated
        self.start_free = start_free
        self.tree = _Tree(max_nodes + 1)
        self._found = None
        self._limit = max_nodes
        # (position, quaternion, way out) of poses in the hand's windows, found once the
        # plain search has grown WINDOW_AFTER_NODES poses without an exit (None: not yet)
        self.window_poses: list[list] | None = None

    # ------------------------------------------------------------------ motions

    def _rotation_free(self, x, qa, qb) -> bool:
        angle = _angle(qa, qb)
        if angle <= 0.0:
            return True
        reach = self.rho * angle * (1.0 + 1e-9) + 1e-15
        xs = x[None]

        def clear_at(ts):
            return self.kernel.clearances(np.repeat(xs, len(ts), axis=0), slerp_many(qa, qb, ts))

        return motion_is_free(clear_at, reach, _EDGE_EVALS, first=3)

    def _translation_free(self, xa, xb, q) -> bool:
        if np.array_equal(xa, xb):
            return True
        return not self.kernel.segment_hits(xa, xb, q, self.hand.under_approximation + CONTACT_TOL)

    def _edge(self, xa, qa, xb, qb) -> int | None:
        """
        Return the kind of a free motion, or ``None``.

        Return the kind of a free motion ``(xa, qa) → (xb, qb)`` (rotation in place at ``xa``
        then translation, or translation then rotation at ``xb``), or ``None``.
        """
        if self._rotation_free(xa, qa, qb) and self._translation_free(xa, xb, qb):
            return ROTATE_FIRST
        if self._translation_free(xa, xb, qa) and self._rotation_free(xb, qa, qb):
            return TRANSLATE_FIRST
        self.stats.edges_rejected += 1
        return None

    # ------------------------------------------------------------------ growing

    def _extend(self, i: int, x, q, way_out=None) -> None:
        """
        Step from node ``i`` toward ``(x, q)`` while the steps are free.

        An exit is tried from each new pose (along ``way_out`` first, when given); sets
        ``self._found`` when one is free.
        """
        t = self.tree
        while t.n < self._limit and time.perf_counter() < self.deadline:
            xa, qa = t.xs[i], t.qs[i]
            qt = q if float(qa @ q) >= 0 else -q
            d = float(np.linalg.norm(x - xa)) + self.rho * _angle(qa, qt)
            if d <= 1e-12:
                return
            alpha = min(1.0, self.step / d)
            xb = xa + alpha * (x - xa)
            qb = qt if alpha >= 1.0 else slerp_many(qa, qt, np.array([alpha]))[0]
            kind = self._edge(xa, qa, xb, qb)
            if kind is None:
                return
            i = t.add(xb, qb, i, kind)
            self.stats.nodes = t.n
            end = self._exit(xb, qb, way_out)
            if end is not None:
                self._found = (i, end)
                return
            if alpha >= 1.0:
                return

    # ------------------------------------------------------------------ exits

    def _clear_of_box(self, x) -> bool:
        """:func:`cage_ros.engine.escape.final_pose_is_clear` with the hand's box kept."""
        gap = np.maximum(np.maximum(self.hand_lo - x, x - self.hand_hi), 0.0)
        return math.sqrt(float(gap @ gap)) > self.rho + self.hand.under_approximation + CONTACT_TOL

    def _exit(self, x, q, way_out=None):
        """
        Return a free straight translation out of the hand, or ``None``.

        Return a free straight translation from ``x`` (orientation ``q``) to a pose clear of the
        hand, or ``None``; ``way_out`` (a unit vector) first, then the direction away from
        the hand's centre and random ones in its half-space.
        """
        away = x - self.centre
        norm = float(np.linalg.norm(away))
        dirs = [away / norm] if norm > 1e-12 else []
        # and a few random directions in the half-space away from the centre
        extra = self.rng.normal(size=(_EXITS_PER_NODE - len(dirs), 3))
        extra /= np.linalg.norm(extra, axis=1, keepdims=True)
        if dirs:
            extra *= np.sign(extra @ dirs[0] + 1e-12)[:, None]
        dirs.extend(extra)
        if way_out is not None:
            dirs.insert(0, np.asarray(way_out, float))
        for d in dirs:
            self.stats.exits_tried += 1
            # far enough along d to leave the sphere that holds the hand's box and the object
            t = float(
                -(away @ d)
                + math.sqrt(max((away @ d) ** 2 - away @ away + self.exit_radius**2, 0.0))
            )
            end = x + t * d
            if self._clear_of_box(end) and self._translation_free(x, end, q):
                return end
        return None

    # ------------------------------------------------------------------ the search

    def _sample(self):
        """
        Return a target ``(x, q, way_out)``.

        Near the tree, at a window pose (approached from inside along its way out, which is then
        tried first for the exit), or uniform.
        """
        self.stats.samples += 1
        t = self.tree
        u = self.rng.random()
        if self.window_poses and NEAR_SHARE <= u < NEAR_SHARE + WINDOW_SHARE:
            pose = self._window_pose(int(self.rng.integers(len(self.window_poses))))
            if pose is not None:
                xw, qw, d = pose
                back = self.rng.uniform(0.0, 1.5 * self.rho)
                return xw - back * d, qw.copy(), d
        if t.n > 1 and u < NEAR_SHARE:  # near the tree: narrow passages
            i = int(self.rng.integers(t.n))
            x = t.xs[i] + self.rng.normal(scale=2 * self.step, size=3)
            if u < NEAR_SHARE * KEEP_ORIENTATION_SHARE:  # a translation only
                return x, t.qs[i].copy(), None
            v = self.rng.normal(scale=2 * self.step / max(self.rho, 1e-9), size=3)
            return x, normalize(quat_multiply(rotvec_quat(v), t.qs[i])), None
        x = self.rng.uniform(self.sample_lo, self.sample_hi)
        return x, random_quaternions(1, self.rng)[0], None

    def _find_windows(self) -> None:
        """
        Find the hand's windows, each with the object turned to pass.

        The hand's windows (:func:`hand_windows`, seen from the start and, when it is off-centre,
        from the hand's centre), each with the object turned to pass
        (:func:`window_orientations`): candidates, moved to the most room nearby
        (:meth:`_retract`) when first drawn.
        """
        origins = [self.x0]
        if float(np.linalg.norm(self.x0 - self.centre)) > 0.25 * self.rho:
            origins.append(self.centre)
        self.window_poses = [[w.point, q, w.direction, False]
                             for w in hand_windows(self.hand, origins, self.rho)
                             for q in window_orientations(self.obj, w)]

    def _window_pose(self, k: int):
        """
        Window candidate ``k`` as ``(x, q, way out)``, retracted the first time.

        ``None`` (and dropped) when it has no room.
        """
        cand = self.window_poses[k]
        if not cand[3]:
            x, q, d, room = self._retract(cand[0], cand[1], cand[2])
            if room <= CONTACT_TOL:
                self.window_poses.pop(k)
                return None
            cand[:] = [x, q, d, True]
            self.stats.windows += 1
        return cand[0], cand[1], cand[2]

    def _retract(self, x, q, d, rounds: int = 5, batch: int = 32):
        """
        Hill-climb of the room in a window.

        The smallest clearance along the line ``x + t·d`` (t from −0.5 ρ to 1.5 ρ) at orientation
        ``q``; random moves of ``x`` (up to 0.1 ρ), ``q`` (8°) and ``d`` (4°), halved each round,
        keeping the best. Returns ``(x, q, d, room)``.
        """
        ts = np.linspace(-0.5, 1.5, 9) * self.rho

        def room(xs, qs, ds):
            pts = xs[:, None, :] + ts[None, :, None] * ds[:, None, :]
            c = self.kernel.clearances(pts.reshape(-1, 3), np.repeat(qs, len(ts), axis=0))
            return c.reshape(len(xs), len(ts)).min(axis=1)

        best_x, best_q, best_d = np.asarray(x, float), normalize(q), np.asarray(d, float)
        best_c = float(room(best_x[None], best_q[None], best_d[None])[0])
        pos, ang, turn = 0.1 * self.rho, math.radians(8.0), math.radians(4.0)
        for _ in range(rounds):
            xs = best_x + self.rng.normal(scale=pos, size=(batch, 3))
            dq = rotvec_quat(self.rng.normal(scale=ang, size=(batch, 3)))
            qs = quat_multiply(dq, np.repeat(best_q[None], batch, axis=0))
            qs /= np.linalg.norm(qs, axis=1, keepdims=True)
            ds = best_d + self.rng.normal(scale=turn, size=(batch, 3))
            ds /= np.linalg.norm(ds, axis=1, keepdims=True)
            half = batch // 2  # half the moves keep the orientation and the way out
            qs[:half], ds[:half] = best_q, best_d
            c = room(xs, qs, ds)
            j = int(np.argmax(c))
            if c[j] > best_c:
                best_x, best_q, best_d, best_c = xs[j], qs[j], ds[j], float(c[j])
            pos, ang, turn = pos / 2, ang / 2, turn / 2
        return best_x, best_q, best_d, best_c

    def _shortcut(self, chain: list[int]) -> list[tuple[int, int]]:
        """
        ``(node, kind of the motion from the previous one)`` along ``chain``.

        With greedy shortcuts: from each node the farthest later node (of a few tried, halving the
        distance) that a free direct motion reaches. Spends at most the search's own time so far,
        and never passes the deadline.
        """
        t = self.tree
        stop = min(self.deadline, time.perf_counter() + max(self.stats.seconds, 0.005))
        out = [(chain[0], ROTATE_FIRST)]
        i = 0
        while i < len(chain) - 1:
            nxt, kind = i + 1, int(t.kind[chain[i + 1]])
            span = len(chain) - 1 - i
            while span >= 2 and time.perf_counter() < stop:
                a, b = chain[i], chain[i + span]
                k = self._edge(t.xs[a], t.qs[a], t.xs[b], t.qs[b])
                if k is not None:
                    nxt, kind = i + span, k
                    break
                span //= 2
            out.append((chain[nxt], kind))
            i = nxt
        return out

    def _path(self, i: int, exit_point) -> list[tuple[np.ndarray, np.ndarray]]:
        t = self.tree
        steps = self._shortcut(t.branch(i))
        poses = [(t.xs[steps[0][0]].copy(), t.qs[steps[0][0]].copy())]
        for (a, _), (b, kind) in zip(steps, steps[1:]):
            xa, qa, xb, qb = t.xs[a], t.qs[a], t.xs[b], t.qs[b]
            mid = (xa, qb) if kind == ROTATE_FIRST else (xb, qa)
            for x, q in (mid, (xb, qb)):
                if not (np.array_equal(x, poses[-1][0]) and np.array_equal(q, poses[-1][1])):
                    poses.append((np.array(x, float), np.array(q, float)))
        poses.append((np.asarray(exit_point, float), poses[-1][1].copy()))
        return poses

    def run(self, deadline: float | None = None, nodes: int | None = None):
        """
        Return a path (list of ``(position, quaternion)``) out of the hand.

        Or ``None`` when the deadline (default: the one given at construction), the tree's size
        ``nodes`` or the node limit comes first.

        A search may be run again with a later deadline or more nodes: it goes on growing
        the same tree.  Stopped by ``nodes`` (not by the deadline), a search does the same
        work on any machine, so its answer is reproducible.
        """
        t0 = time.perf_counter()
        if deadline is not None:
            self.deadline = deadline
        t = self.tree
        limit = self.max_nodes if nodes is None else min(self.max_nodes, int(nodes))
        try:
            if t.n == 0:
                # the start must be free by the exact test (a mesh's interior included): from
                # there on, checked motions keep the surfaces apart, so they stay free
                exact = self.start_free or not point_in_collision(self.hand, self.obj, self.x0,
                                                                  quat_to_matrix(self.q0))
                if not exact or \
                        float(self.kernel.clearances(self.x0[None],
                                                     self.q0[None])[0]) <= CONTACT_TOL:
                    return None
                root = t.add(self.x0, self.q0, -1)
                self.stats.nodes = t.n
                end = self._exit(self.x0, self.q0)
                if end is not None:
                    return self._path(root, end)
            self._limit = limit
            while t.n < limit and time.perf_counter() < self.deadline:
                if self.window_poses is None and t.n >= WINDOW_AFTER_NODES:
                    self._find_windows()
                x, q, way_out = self._sample()
                self._extend(t.nearest(x, q, self.rho), x, q, way_out)
                if self._found is not None:
                    return self._path(*self._found)
            return None
        finally:
            self.stats.seconds += time.perf_counter() - t0
