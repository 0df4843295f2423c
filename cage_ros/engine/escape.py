"""
Escape paths: checking a motion against the exact geometry, and finding one.

A path is a list of poses ``(position (3,), quaternion (x, y, z, w))``.  Consecutive poses
differ either in position only (a straight translation at fixed orientation) or in
orientation only (the shortest rotation — slerp — about the object's reference point at
fixed position); ``q`` and ``−q`` are the same orientation.  That is the motion the
checker proves collision-free, and the one a user should execute.

Checking (:func:`verify_path`) — the part that soundness rests on
-----------------------------------------------------------------
* The first pose must be collision-free by the exact test
  (:func:`cage_ros.engine.cobstacle.point_in_collision`, which also covers the interior of closed
  mesh objects) and have positive clearance; after that only the surfaces can meet first,
  so checking the motion of the convex pieces/parts is enough.  Touching counts as a
  collision: every pose of a proved motion has clearance above :data:`CONTACT_TOL`.
* A translation of a convex object part past a convex robot piece is collision-free iff the
  segment of reference-point positions misses the C-obstacle polytope
  ``piece ⊕ (−R·part)`` (:func:`cage_ros.engine.geometry.minkowski_halfspaces`; any subset of its
  supporting half-spaces describes a superset, so the test can only err towards
  "collides").  The segment is clipped against the half-spaces grown by the hand's
  ``under_approximation`` plus :data:`CONTACT_TOL` (Cyrus–Beck).
* Every other motion (rotations; translations of spheres, or past robot spheres) is checked
  by bisection on a *clearance lower bound* ``c`` (metres) between object and hand:
  over a parameter interval of length ``L`` no object point moves farther than
  ``reach·L`` from where it is at either end (translation: ``reach = |Δx|``; rotation by
  ``φ``: ``2r·sin(φL/2) <= r·φ·L`` with ``r`` the largest distance from the reference
  point to the object, computed from its parts, :func:`reach_radius`).  For any
  ``t`` in the interval the distance is at least ``max(c_a − reach·(t−a), c_b − reach·(b−t))``
  ``>= (c_a + c_b − reach·L)/2``, so the interval is free when ``c_a + c_b > reach·L``;
  otherwise it is halved (bounded depth and number of evaluations: a motion that
  cannot be proved is rejected).
* The clearance lower bound for convex pairs is ``max_k (n_k·x − h_k)`` over supporting
  half-spaces with unit normals (the C-obstacle lies in each of them); the hand's
  ``under_approximation`` is subtracted.
* The last pose must have the object's bounding sphere (:func:`reach_radius`, grown by
  the ``under_approximation``) clear of the hand's bounding box: from there a straight
  translation away from the box goes to infinity.
* Positions and quaternions must be finite and the quaternions unit (within 1e-6; they
  are normalised before use); a step may not move and turn at once.

Finding a path (:class:`EscapePlanner`)
---------------------------------------
Heuristics only — every path is checked by :func:`verify_path` before it is returned.
The nominal cell graph gives a chain of (orientation, component) nodes from the start to
the boundary.  Rotations between consecutive orientations happen at roomy *witness*
positions (largest distance transform of the intersection of the two components).
Each translation leg is planned on a local voxel grid with a *clearance field* (the signed
clearance lower bound at each voxel centre, for the leg's exact orientation) by a widest
path (largest bottleneck clearance).  Where a leg step fails the exact check, that stretch
is re-planned on a finer local grid (h/2, h/4 …) and spliced in.  Where a leg's bottleneck
is too small at the sampled orientation (a narrow passage that only a few orientations
pass), the orientation is optimised locally (a pattern search on SO(3) around it that
maximises the bottleneck clearance of the leg's narrowest stretch).  Meshes are planned
around their convex hull (cautious) and checked with their real triangles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

import numpy as np

from .cache import Cache, identity
from .clearance import _sphere_clearance, kernel, motion_is_free, pair_table
from .cobstacle import box_slices, point_in_collision, VoxelGrid
from .geometry import HandGeometry, minkowski_halfspaces, piece_set, point_piece_distance
from .objects import ObjectShape
from .rotations import quat_multiply, quat_to_matrix, rotation_angle, slerp, slerp_many

#: a pose whose clearance is below this (metres) counts as touching: not free
CONTACT_TOL = 1e-8
#: deepest bisection of one step (2^-MAX_DEPTH of its length)
MAX_DEPTH = 40
#: most clearance evaluations spent on proving one step free by bisection
MAX_STEP_EVALS = 4000
#: relative safety factor on the reach of a motion (covers rounding in angles)
_REACH_SAFETY = 1.0 + 1e-9

#: objects with more convex parts than this (meshes) take the bounding-sphere path
_FEW_PARTS = 4

_OFFSETS26 = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                       if (a, b, c) != (0, 0, 0)], dtype=np.int64)
_AXES = np.concatenate([np.eye(3), -np.eye(3)])


# ======================================================================================
# Exact continuous checks
# ======================================================================================

def pair_halfspaces(piece, part, rotation):
    """
    Supporting half-spaces ``n·x <= h`` (unit ``n``) of the C-obstacle ``piece ⊕ (−R·part)``.

    :func:`~cage_ros.engine.geometry.minkowski_halfspaces` plus the six coordinate directions
    (exact support values), so that the set is never empty and always bounded.
    """
    r = np.asarray(rotation, dtype=float)
    n, h = minkowski_halfspaces(piece, part, r)
    pv = part.vertices @ r.T
    hax = np.max(_AXES @ piece.vertices.T, axis=1) + np.max(-_AXES @ pv.T, axis=1)
    return np.concatenate([n, _AXES]), np.concatenate([h, hax])


_PART_SPHERES = Cache(max_items=64)


def _part_spheres(obj: ObjectShape):
    """Bounding spheres ``(centres (P, 3), radii (P,))`` of the object's parts (cached)."""
    hit = _PART_SPHERES.get(identity(obj))
    if hit is not None:
        return hit
    centres = np.array([(p.vertices.min(axis=0) + p.vertices.max(axis=0)) / 2 for p in obj.parts])
    radii = np.array([float(np.max(np.linalg.norm(p.vertices - c, axis=1)))
                      for p, c in zip(obj.parts, centres)])
    _PART_SPHERES.put(identity(obj), (centres, radii))
    return centres, radii


def clearance(hand: HandGeometry, obj: ObjectShape, position, rotation) -> float:
    """
    Return a lower bound on the distance between the object at this pose and the hand (metres).

    Zero or negative means the two may touch or overlap.  The hand's
    ``under_approximation`` (true geometry beyond its pieces) is subtracted.
    """
    if _kernel_bound(obj):
        x = np.asarray(position, dtype=float)
        r = np.asarray(rotation, dtype=float)
        return float(kernel(hand, obj).clearances(x[None], r[None])[0])
    return _clearance(hand, obj, position, rotation) - hand.under_approximation


def _kernel_bound(obj: ObjectShape) -> bool:
    """
    Is :func:`clearance` computed by the compiled kernel?  For every polytope object.

    For objects of a few convex parts it is the same bound as :func:`_clearance`; for a mesh the
    one-pose code also takes each part's bounding sphere (a second lower bound, tighter far from
    the hand), which the kernel leaves out: its bound is never higher, so a motion it proves is
    proved by the one-pose bound too (it may need more, much cheaper, bisection steps).
    """
    return not obj.is_sphere


def _clearance(hand: HandGeometry, obj: ObjectShape, position, rotation) -> float:
    """
    Return the one-pose reference of :func:`clearance` (before ``under_approximation``).

    For polytope objects :class:`cage_ros.engine.clearance.PairKernel` computes the same bound.
    """
    x = np.asarray(position, dtype=float)
    r = np.asarray(rotation, dtype=float)
    best = math.inf
    if obj.is_sphere:
        if hand.pieces:  # min over pieces of point_piece_distance, compiled (PieceSet)
            best = float(piece_set(hand).distances(x[None])[0]) - obj.radius
        if len(hand.spheres):
            d = np.linalg.norm(hand.spheres[:, :3] - x, axis=1) - hand.spheres[:, 3] - obj.radius
            best = min(best, float(d.min()))
        return best
    parts = obj.parts
    if len(parts) > _FEW_PARTS:
        # many parts (a mesh): visit (piece, part) pairs in the order of a cheap lower
        # bound (distance from the part's bounding sphere to the piece) and stop when the
        # bound reaches the best exact value found; the rest cannot lower the minimum.
        centres, radii = _part_spheres(obj)
        world = centres @ r.T + x
        for piece in hand.pieces:
            lb = point_piece_distance(world, piece) - radii
            for k in np.argsort(lb):
                if lb[k] >= best:
                    break
                n, h = pair_halfspaces(piece, parts[k], r)
                best = min(best, max(float(np.max(n @ x - h)), float(lb[k])))
    elif hand.pieces:
        # every point y of a pair's polytope has n·y <= h, so |x - y| >= n·x - h
        best = min(best, float(pair_table(hand, obj, r).max_violation(x).min()))
    for sphere in hand.spheres:
        local = (sphere[:3] - x) @ r
        for part in parts:
            best = min(best, float(point_piece_distance(local[None], part)[0]) - sphere[3])
    return best


def _segment_hits_polytope(xa: np.ndarray, xb: np.ndarray, n: np.ndarray, h: np.ndarray,
                           margin: float = 0.0) -> bool:
    """
    Tell whether the segment [xa, xb] meets {x : n·x <= h + margin + CONTACT_TOL} (Cyrus–Beck).

    Conservative: a parallel constraint is treated as satisfied unless the segment lies
    clearly outside it, and the tolerance only grows the polytope.
    """
    d = xb - xa
    num = h + margin + CONTACT_TOL - n @ xa
    den = n @ d
    t0, t1 = 0.0, 1.0
    par = np.abs(den) <= 1e-18
    if np.any(par & (num < 0)):
        return False
    pos, neg = den > 1e-18, den < -1e-18
    if pos.any():
        t1 = min(t1, float(np.min(num[pos] / den[pos])))
    if neg.any():
        t0 = max(t0, float(np.max(num[neg] / den[neg])))
    return t0 <= t1 + 1e-12


def translation_is_free(hand: HandGeometry, obj: ObjectShape, xa, xb, rotation,
                        max_evals: int = MAX_STEP_EVALS, margin: float = 0.0) -> bool:
    """
    Tell whether the straight translation from ``xa`` to ``xb`` at fixed ``rotation`` is free.

    ``margin >= 0`` (metres) demands at least that much clearance (planning uses it to
    keep paths off the obstacles; a larger margin only makes the test stricter).
    """
    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    r = np.asarray(rotation, float)
    margin = max(0.0, float(margin))
    length = float(np.linalg.norm(xb - xa)) * _REACH_SAFETY
    if obj.is_sphere:
        return _bisect(lambda t: clearance(hand, obj, xa + t * (xb - xa), r) - margin, length,
                       max_evals)
    if len(hand.spheres):
        if not _bisect(lambda t: _sphere_clearance(hand, obj, xa + t * (xb - xa), r) - margin,
                       length, max_evals):
            return False
    u = hand.under_approximation + margin
    return not kernel(hand, obj).segment_hits(xa, xb, r, u + CONTACT_TOL)


def normalize(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q)


def reach_radius(obj: ObjectShape) -> float:
    """
    Largest distance (m) from the reference point to a point of the object's parts.

    Computed from the parts themselves (not trusting ``obj.circumradius`` alone).
    """
    hit = _REACH_RADIUS.get(identity(obj))
    if hit is not None:
        return hit
    r = float(obj.circumradius)
    if obj.is_sphere:
        r = max(r, float(obj.radius))
    for p in obj.parts:
        r = max(r, float(np.max(np.linalg.norm(p.vertices, axis=1))))
    _REACH_RADIUS.put(identity(obj), r)
    return r


_REACH_RADIUS = Cache(max_items=64)


def rotation_is_free(hand: HandGeometry, obj: ObjectShape, x, qa, qb,
                     max_evals: int = MAX_STEP_EVALS) -> bool:
    """Tell whether the slerp rotation from ``qa`` to ``qb`` at fixed position ``x`` is free."""
    if obj.is_sphere:  # a rotation of a sphere about its centre moves nothing
        return clearance(hand, obj, x, np.eye(3)) > CONTACT_TOL
    reach = reach_radius(obj) * rotation_angle(qa, qb) * _REACH_SAFETY + 1e-15
    if not _kernel_bound(obj):
        return _bisect(lambda t: clearance(hand, obj, x, quat_to_matrix(slerp(qa, qb, t))), reach,
                       max_evals)
    k = kernel(hand, obj)
    xs = np.asarray(x, dtype=float)[None]

    def clear_at(ts):  # a batch of parameters at once (the same bound as `clearance`)
        return k.clearances(np.repeat(xs, len(ts), axis=0), slerp_many(qa, qb, ts))

    return motion_is_free(clear_at, reach, max_evals)


def _bisect(clear_at, reach: float, max_evals: int = MAX_STEP_EVALS) -> bool:
    """
    Return True when a motion with parameter ``t ∈ [0, 1]`` is proved collision-free.

    ``clear_at(t)`` is a clearance lower bound at ``t``; ``reach`` bounds how far any object
    point moves per unit of ``t`` (see the module docstring).  An interval ``[a, b]`` is
    free when ``c_a + c_b > reach·(b − a)`` (both ends positive); otherwise it is halved.
    """
    ca, cb = clear_at(0.0), clear_at(1.0)
    evals = 2
    stack = [(0.0, 1.0, ca, cb, 0)]
    while stack:
        a, b, ca, cb, depth = stack.pop()
        if ca <= CONTACT_TOL or cb <= CONTACT_TOL:
            return False
        if ca + cb > reach * (b - a) + 2 * CONTACT_TOL:
            continue
        if depth >= MAX_DEPTH or evals >= max_evals:
            return False
        m = (a + b) / 2.0
        cm = clear_at(m)
        evals += 1
        stack.append((m, b, cm, cb, depth + 1))
        stack.append((a, m, ca, cm, depth + 1))
    return True


def final_pose_is_clear(hand: HandGeometry, obj: ObjectShape, position) -> bool:
    """Tell whether the object's bounding sphere at ``position`` clears the hand's bounding box."""
    x = np.asarray(position, float)
    lo, hi = hand.bounds()
    gap = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return float(np.linalg.norm(gap)) > reach_radius(obj) + hand.under_approximation + CONTACT_TOL


def verify_step(hand: HandGeometry, obj: ObjectShape, pa, pb,
                max_evals: int = MAX_STEP_EVALS) -> str:
    """Check one step of a path; ``''`` when it is proved free, else the reason."""
    (xa, qa), (xb, qb) = pa, pb
    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    moved = bool(np.any(xa != xb))
    turned = (
        bool(np.any(np.asarray(qa, float) != np.asarray(qb, float))) and rotation_angle(qa, qb) > 0
    )
    if moved and turned:
        return 'changes position and orientation at once'
    if moved and not translation_is_free(hand, obj, xa, xb, quat_to_matrix(normalize(qa)),
                                         max_evals):
        return 'translation collides'
    if turned and not rotation_is_free(hand, obj, xa, normalize(qa), normalize(qb), max_evals):
        return 'rotation could not be proved free'
    return ''


def verify_path(hand: HandGeometry, obj: ObjectShape, poses, start=None) -> tuple[bool, str]:
    """
    Check a path as a continuous motion; returns ``(ok, why_not)``.

    ``start``: optional ``(position, quaternion)`` the path must begin with.
    """
    if len(poses) < 2:
        return False, 'a path needs at least two poses'
    for k, (x, q) in enumerate(poses):
        x, q = np.asarray(x, float), np.asarray(q, float)
        if (
            x.shape != (3,)
            or q.shape != (4,)
            or not (np.all(np.isfinite(x)) and np.all(np.isfinite(q)))
        ):
            return False, f'pose {k} is not a finite position and quaternion'
        if abs(float(np.linalg.norm(q)) - 1.0) > 1e-6:
            return False, f'pose {k} has a non-unit quaternion'
    if start is not None:
        x0, q0 = np.asarray(start[0], float), normalize(start[1])
        if np.any(np.asarray(poses[0][0], float) != x0) or rotation_angle(poses[0][1], q0) > 1e-12:
            return False, 'the path does not begin at the start pose'
    x_first, q_first = poses[0]
    if point_in_collision(hand, obj, np.asarray(x_first, float),
                          quat_to_matrix(normalize(q_first))):
        return False, 'the first pose collides'
    if clearance(hand, obj, x_first, quat_to_matrix(normalize(q_first))) <= CONTACT_TOL:
        return False, 'the first pose touches the hand'
    for k in range(len(poses) - 1):
        why = verify_step(hand, obj, poses[k], poses[k + 1])
        if why:
            return False, f'step {k}: {why}'
    if not final_pose_is_clear(hand, obj, poses[-1][0]):
        return False, "the last pose is not clear of the hand's bounding box"
    return True, ''


# ======================================================================================
# Quaternion helpers
# ======================================================================================

def exp_rotation(v: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``v`` (axis · angle, rad)."""
    v = np.asarray(v, float)
    a = float(np.linalg.norm(v))
    if a < 1e-300:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.concatenate([v / a * math.sin(a / 2), [math.cos(a / 2)]])


def perturb(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``exp(v) · q`` (a world-frame rotation by ``v`` after ``q``), sign kept near ``q``."""
    out = normalize(quat_multiply(exp_rotation(v), q))
    return out if float(out @ q) >= 0 else -out


def nearest_member(reduced, rep: int, q_current) -> np.ndarray:
    """Return the orientation of class ``rep`` nearest to ``q_current`` (same hemisphere)."""
    q = normalize(q_current)
    if reduced.symmetry == 'full':
        return q.copy()
    if reduced.symmetry in ('axial', 'axial_flip'):
        r = quat_to_matrix(q)
        axis = r[:, 2]
        target = quat_to_matrix(reduced.quaternions[rep])[:, 2]
        if reduced.symmetry == 'axial_flip' and float(axis @ target) < 0:
            target = -target
        out = quat_multiply(_shortest_arc(axis, target), q)
    else:
        members = reduced.class_members(rep)
        out = members[int(np.argmax(np.abs(members @ q)))]
    out = normalize(out)
    return out if float(out @ q) >= 0 else -out


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion of the smallest rotation taking unit vector ``a`` to ``b``."""
    c = np.cross(a, b)
    d = float(a @ b)
    if d < -1 + 1e-12:
        perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        return np.array([*perp, 0.0])
    return normalize(np.array([*c, 1.0 + d]))


# ======================================================================================
# Planning primitives: local grids, clearance fields, widest paths
# ======================================================================================

def local_grid(anchor, h: float, lo, hi) -> tuple[VoxelGrid, tuple[int, int, int]]:
    """
    Return a grid of voxel ``h`` covering ``[lo, hi]`` whose voxel centres include ``anchor``.

    Returns the grid and the index of the voxel centred on ``anchor``.  Grids built with
    the same anchor and voxel sizes ``h / 2^k`` are nested: every centre of the coarser
    one is a centre of the finer one.
    """
    anchor = np.asarray(anchor, float)
    lo = np.minimum(np.asarray(lo, float), anchor)
    hi = np.maximum(np.asarray(hi, float), anchor)
    kmin = np.floor((lo - anchor) / h + 1e-9).astype(int)
    kmax = np.ceil((hi - anchor) / h - 1e-9).astype(int)
    shape = tuple(int(v) for v in kmax - kmin + 1)
    origin = anchor + (kmin - 0.5) * h
    return VoxelGrid(tuple(float(v) for v in origin), float(h),
                     shape), tuple(int(v) for v in -kmin)


def clearance_field(hand: HandGeometry, obj: ObjectShape, rotation, grid: VoxelGrid,
                    cap: float, check=None) -> np.ndarray:
    """
    Return the clearance lower bound at every voxel centre of ``grid``.

    Return the clearance lower bound (metres, as :func:`clearance` without the hand's
    ``under_approximation``) at every voxel centre of ``grid`` for the object at
    ``rotation``, capped at ``cap``.  Negative inside the C-obstacle.  A planning aid.
    """
    r = np.asarray(rotation, float)
    f = np.full(grid.shape, cap, dtype=float)
    centres = [grid.axis_centres(a) for a in range(3)]
    if obj.is_sphere:
        if hand.pieces:  # exact distances (a lower bound is all planning needs)
            dist = np.full(grid.shape, np.inf)
            piece_set(hand).raster(grid, obj.radius + cap, obj.radius + cap, 0, dist)
            np.minimum(f, dist - obj.radius, out=f)
        for s in hand.spheres:
            sl, pts = box_slices(grid, s[:3] - s[3] - obj.radius - cap,
                                 s[:3] + s[3] + obj.radius + cap)
            if sl is None:
                continue
            d = np.linalg.norm(pts - s[:3], axis=1) - s[3] - obj.radius
            f[sl] = np.minimum(f[sl], d.reshape(f[sl].shape))
        return f
    table = pair_table(hand, obj, r) if hand.pieces else None
    for k in range(len(hand.pieces) * len(obj.parts)):
        if check is not None:
            check()
        n, h = table.pair(k)
        # the six axis half-spaces are the last rows: the C-obstacle's bounding box
        lo, hi = -h[-3:] - cap, h[-6:-3] + cap
        ranges = [grid.index_range(lo[a], hi[a], a) for a in range(3)]
        if any(a >= b for a, b in ranges):
            continue
        xs, ys, zs = (centres[a][ranges[a][0]:ranges[a][1]] for a in range(3))
        acc = np.full((len(xs), len(ys), len(zs)), -np.inf)
        for m in np.flatnonzero(np.isfinite(h)):  # n·x − h is separable in x, y, z
            xy = (n[m, 0] * xs - h[m])[:, None] + (n[m, 1] * ys)[None, :]
            np.maximum(acc, xy[:, :, None] + (n[m, 2] * zs)[None, None, :], out=acc)
        sl = tuple(slice(a, b) for a, b in ranges)
        np.minimum(f[sl], acc, out=f[sl])
    for s in hand.spheres:
        for part in obj.parts:
            pr = part.vertices @ r.T
            sl, pts = box_slices(grid, s[:3] - pr.max(axis=0) - s[3] - cap,
                                 s[:3] - pr.min(axis=0) + s[3] + cap)
            if sl is None:
                continue
            d = point_piece_distance((s[:3] - pts) @ r, part) - s[3]
            f[sl] = np.minimum(f[sl], d.reshape(f[sl].shape))
    return f


def _connected(mask: np.ndarray, start: int, goal: np.ndarray) -> bool:
    import cc3d

    labels = cc3d.connected_components(mask, connectivity=26)
    ls = labels.flat[start]
    return bool(ls > 0 and np.any(labels[goal] == ls))


def widest_path(fieldv: np.ndarray, start, goal: np.ndarray, want_path: bool = True,
                roomy: float | None = None, check=None):
    """
    Find the widest voxel path from ``start`` to a goal voxel.

    Return the largest ``τ`` such that ``start`` and some ``goal`` voxel are 26-connected through
    voxels with ``field >= τ``, and a voxel path through them: the shortest, or with
    ``roomy`` (metres) the cheapest when steps near the obstacles cost more.  ``None``
    without a goal.  ``check()`` runs at every step of the searches (it may raise: a
    deadline).
    """
    shape = fieldv.shape
    s = int(np.ravel_multi_index(start, shape))
    if not goal.any():
        return None
    top = min(float(fieldv.flat[s]), float(fieldv[goal].max()))
    vals = np.unique(fieldv[fieldv <= top])
    lo, hi = 0, len(vals) - 1
    while lo < hi:
        if check is not None:
            check()
        mid = (lo + hi + 1) // 2
        if _connected(fieldv >= vals[mid], s, goal):
            lo = mid
        else:
            hi = mid - 1
    tau = float(vals[lo])
    if not want_path:
        return tau, None
    if roomy is None:
        path = bfs_voxels(fieldv >= tau, tuple(int(v) for v in start), goal, check=check)
    else:
        # prefer voxels far from the obstacles: steps cost 1 (clearance >= roomy) to 4
        frac = np.clip((roomy - fieldv) / roomy, 0.0, 1.0)
        cost = (1 + np.rint(3 * frac)).astype(np.int64)
        path = weighted_bfs(fieldv >= tau, cost, tuple(int(v) for v in start), goal, check=check)
    return tau, path


def _free_neighbours(nodes: np.ndarray, shape, flat_free: np.ndarray):
    """
    Return the free 26-neighbours ``nbf`` of flat voxel indices ``nodes`` in a grid of ``shape``.

    With the node ``src`` each one was reached from (both flat, one entry per pair).
    """
    coords = np.stack(np.unravel_index(nodes, shape), axis=1)
    nb = coords[:, None, :] + _OFFSETS26[None]
    ok = np.all((nb >= 0) & (nb < np.asarray(shape)), axis=2)
    src = np.repeat(nodes, 26).reshape(-1, 26)[ok]
    nbf = np.ravel_multi_index(nb[ok].T, shape)
    keep = flat_free[nbf]
    return nbf[keep], src[keep]


def weighted_bfs(free: np.ndarray, cost: np.ndarray, start, goal: np.ndarray, check=None):
    """
    Cheapest 26-connected voxel path through ``free`` from ``start`` to a ``goal`` voxel.

    Entering voxel ``v`` costing ``cost[v]`` (small positive integers; Dial's buckets).
    """
    shape = free.shape
    flat_free, flat_goal, flat_cost = free.ravel(), goal.ravel(), cost.ravel()
    s = int(np.ravel_multi_index(start, shape))
    if not flat_free[s]:
        return None
    big = np.iinfo(np.int64).max
    dist = np.full(free.size, big, dtype=np.int64)
    parent = np.full(free.size, -1, dtype=np.int64)
    dist[s], parent[s] = 0, s
    buckets: dict[int, list[np.ndarray]] = {0: [np.array([s], dtype=np.int64)]}
    while buckets:
        if check is not None:
            check()
        d = min(buckets)
        nodes = np.unique(np.concatenate(buckets.pop(d)))
        nodes = nodes[dist[nodes] == d]
        if len(nodes) == 0:
            continue
        hit = nodes[flat_goal[nodes]]
        if len(hit):
            return _trace_back(parent, int(hit[0]), shape)
        nbf, src = _free_neighbours(nodes, shape, flat_free)
        nd = d + flat_cost[nbf]
        better = nd < dist[nbf]
        nbf, src, nd = nbf[better], src[better], nd[better]
        if len(nbf) == 0:
            continue
        order = np.lexsort((nd, nbf))  # per voxel, the cheapest first
        nbf, src, nd = nbf[order], src[order], nd[order]
        first = np.concatenate([[True], nbf[1:] != nbf[:-1]])
        nbf, src, nd = nbf[first], src[first], nd[first]
        dist[nbf], parent[nbf] = nd, src
        for value in np.unique(nd):
            buckets.setdefault(int(value), []).append(nbf[nd == value])
    return None


def _trace_back(parent: np.ndarray, node: int, shape) -> list[tuple[int, int, int]]:
    """Return the voxel path from the search's root (its own parent) to ``node``."""
    path = [node]
    while parent[node] != node:
        node = int(parent[node])
        path.append(node)
    return [tuple(int(v) for v in np.unravel_index(p, shape)) for p in reversed(path)]


def bfs_voxels(free: np.ndarray, start: tuple[int, int, int], goal: np.ndarray | None = None,
               check=None):
    """
    Shortest 26-connected voxel path through ``free`` from ``start`` to a ``goal`` voxel.

    (default: any voxel on the box boundary). Returns a list of index triples or None.
    """
    shape = free.shape
    if goal is None:
        goal = np.zeros(shape, dtype=bool)
        goal[0], goal[-1], goal[:, 0], goal[:, -1], goal[:, :, 0], goal[:, :, -1] = (True,) * 6
    flat_free = free.ravel()
    flat_goal = goal.ravel()
    s = int(np.ravel_multi_index(start, shape))
    if not flat_free[s]:
        return None
    parent = np.full(free.size, -1, dtype=np.int64)
    parent[s] = s
    frontier = np.array([s], dtype=np.int64)
    while len(frontier):
        if check is not None:
            check()
        hit = frontier[flat_goal[frontier]]
        if len(hit):
            return _trace_back(parent, int(hit[0]), shape)
        nbf, src = _free_neighbours(frontier, shape, flat_free)
        new = parent[nbf] < 0
        nbf, src = nbf[new], src[new]
        nbf, first = np.unique(nbf, return_index=True)
        parent[nbf] = src[first]
        frontier = nbf
    return None


def compress(points: list[np.ndarray]) -> list[np.ndarray]:
    """Drop interior points of straight runs of equally spaced points."""
    if len(points) <= 2:
        return list(points)
    out = [points[0]]
    for k in range(1, len(points) - 1):
        d1 = points[k] - points[k - 1]
        d2 = points[k + 1] - points[k]
        if not np.allclose(d1, d2, rtol=0, atol=1e-12):
            out.append(points[k])
    out.append(points[-1])
    return out


# ======================================================================================
# The planner
# ======================================================================================

@dataclass
class Leg:
    """A translation leg at one orientation: its start, goal and search box."""

    start: np.ndarray            # position (metres), a lattice point
    goal_point: np.ndarray | None  # a position to reach, or None: reach the outside
    lo: np.ndarray               # search box (metres)
    hi: np.ndarray


@dataclass
class PlanStats:
    legs: int = 0
    refined_stretches: int = 0
    finest_voxel: float = math.inf
    orientation_searches: int = 0
    orientation_evals: int = 0
    orientation_moves: list = field(default_factory=list)   # degrees moved per search
    notes: list = field(default_factory=list)

    def summary(self) -> str:
        parts = [f"{self.legs} translation leg{'s' if self.legs != 1 else ''}"]
        if self.refined_stretches:
            parts.append(f'{self.refined_stretches} '
                         f"stretch{'es' if self.refined_stretches != 1 else ''} "
                         f're-planned on finer voxels '
                         f'(down to {self.finest_voxel * 1000:g} mm)')
        if self.orientation_searches:
            moved = ', '.join(f'{m:.1f}°' for m in self.orientation_moves)
            parts.append(f'{self.orientation_searches} local orientation '
                         f"search{'es' if self.orientation_searches != 1 else ''} "
                         f'({self.orientation_evals} orientations tried; moved {moved})')
        return ', '.join(parts)


class PlanTimeout(Exception):
    pass


class EscapePlanner:
    """
    Turns a chain of cells into a checked escape path (see the module docstring).

    Parameters
    ----------
    hand, obj : the scene.
    x0, q0 : the start pose.
    h : voxel size of the nominal grid (metres); local grids use ``h / 2^k``.
    covering_radius : of the orientation grid (rad); bounds local orientation searches.
    deadline : ``time.perf_counter()`` value after which planning gives up.
    max_refine : how many halvings of the voxel size local re-planning may use.

    """

    def __init__(self, hand: HandGeometry, obj: ObjectShape, x0, q0, h: float,
                 covering_radius: float, deadline: float, max_refine: int = 3,
                 max_local_voxels: int = 400_000):
        self.hand, self.obj = hand, obj
        self.x0 = np.asarray(x0, float)
        self.q0 = normalize(q0)
        self.h = float(h)
        self.theta = float(covering_radius)
        self.deadline = deadline
        self.max_refine = max_refine
        self.max_local_voxels = max_local_voxels
        self.stats = PlanStats()
        lo, hi = hand.bounds()
        self.hand_lo, self.hand_hi = lo, hi
        self.rc = obj.circumradius
        self.plan_obj = _planning_proxy(obj)
        self._rot_cache: dict = {}
        self.margins: list[float] = []
        self.leg_limit = 1 << 30

    # ---------------------------------------------------------------- utilities

    def _check_time(self):
        if time.perf_counter() > self.deadline:
            raise PlanTimeout()

    def outside(self, pts: np.ndarray, margin: float) -> np.ndarray:
        gap = np.maximum(np.maximum(self.hand_lo - pts, pts - self.hand_hi), 0.0)
        return np.linalg.norm(gap, axis=-1) > self.rc + self.hand.under_approximation + margin

    def _leg_grid(self, leg: Leg, h: float):
        grid, start = local_grid(leg.start, h, leg.lo, leg.hi)
        return grid, start

    def _goal_mask(self, grid: VoxelGrid, leg: Leg, h: float) -> np.ndarray:
        goal = np.zeros(grid.shape, dtype=bool)
        if leg.goal_point is not None:
            idx = np.round((leg.goal_point - np.asarray(grid.origin)) / h - 0.5).astype(int)
            if np.all(idx >= 0) and np.all(idx < np.asarray(grid.shape)):
                goal[tuple(idx)] = True
            return goal
        axes = [grid.axis_centres(a) for a in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1)
        return self.outside(pts, h)

    def field(self, q, grid: VoxelGrid) -> np.ndarray:
        self._check_time()
        cap = max(4 * grid.voxel_size, 0.002)
        return clearance_field(self.hand, self.plan_obj, quat_to_matrix(q), grid, cap,
                               check=self._check_time) \
            - self.hand.under_approximation

    # ---------------------------------------------------------------- translations

    def leg_bottleneck(self, q, leg: Leg, h: float, want_path: bool = True):
        """(τ, grid, field, start index, goal mask, voxel path) of a leg at orientation ``q``."""
        grid, start = self._leg_grid(leg, h)
        f = self.field(q, grid)
        goal = self._goal_mask(grid, leg, h)
        res = widest_path(f, start, goal, want_path, roomy=2.0 * h, check=self._check_time)
        if res is None:
            return -math.inf, grid, f, start, goal, None
        return res[0], grid, f, start, goal, res[1]

    def plan_translation(self, q, leg: Leg, h: float, depth: int = 0, pre=None):
        """
        Return a checked polyline of positions along the leg, or ``None``.

        Return a checked polyline of positions at orientation ``q`` from ``leg.start`` to its goal,
        or ``None``.  Failing stretches are re-planned on grids of ``h/2`` (recursively).
        """
        rot = quat_to_matrix(q)
        if pre is None:
            tau, grid, f, start, goal, vox = self.leg_bottleneck(q, leg, h)
        else:
            tau, grid, f, start, goal, vox = pre
        self.stats.finest_voxel = min(self.stats.finest_voxel, h)
        if vox is None or tau <= -h * math.sqrt(3) / 2 - 1e-12:
            return None  # even the over-approximated free space is closed
        pts = [grid.centre(v) for v in vox]
        vals = [float(f[v]) for v in vox]
        if leg.goal_point is not None and np.any(pts[-1] != leg.goal_point):
            pts.append(np.asarray(leg.goal_point, float))
            vals.append(vals[-1])
        n = len(pts)
        # keep a margin from the obstacles where the passage allows it
        margin = min(max(0.5 * tau, 0.0), 0.5 * h)
        bad = self._bad_steps(pts, rot, margin)
        if bad.any() and depth >= self.max_refine and margin > 0:
            margin = 0.0
            bad = self._bad_steps(pts, rot, margin)
        if not bad.any():
            self.margins.append(margin)
            return compress(pts)
        if depth >= self.max_refine:
            return None
        # stretches around the failing steps, between roomy points, merged
        roomy = h * math.sqrt(3)
        stretches: list[list[int]] = []
        for a in np.flatnonzero(bad):
            lo_i, hi_i = int(a), int(a) + 1
            while lo_i > 0 and vals[lo_i] < roomy and a - lo_i < 10:
                lo_i -= 1
            while hi_i < n - 1 and vals[hi_i] < roomy and hi_i - a < 10:
                hi_i += 1
            if stretches and lo_i <= stretches[-1][1]:
                stretches[-1][1] = max(stretches[-1][1], hi_i)
            else:
                stretches.append([lo_i, hi_i])
        out = [pts[0]]
        k = 0
        for lo_i, hi_i in stretches:
            out.extend(pts[k + 1:lo_i + 1])
            seg = np.asarray(pts[lo_i:hi_i + 1])
            margin = 3.5 * h
            sub = Leg(pts[lo_i], pts[hi_i], seg.min(axis=0) - margin, seg.max(axis=0) + margin)
            if self._leg_grid(sub, h / 2)[0].size > self.max_local_voxels:
                return None  # too long a stretch to re-plan finely
            self.stats.refined_stretches += 1
            piece = self.plan_translation(q, sub, h / 2, depth + 1)
            if piece is None:
                return None
            out.extend(piece[1:])
            k = hi_i
        out.extend(pts[k + 1:])
        return compress(out)

    def _bad_steps(self, pts, rot, margin: float) -> np.ndarray:
        """Which unit steps of a polyline fail the exact check (straight runs tested first)."""
        n = len(pts)
        bad = np.zeros(max(n - 1, 0), dtype=bool)
        k = 0
        while k < n - 1:
            self._check_time()
            j = k + 1
            d = pts[j] - pts[k]
            while j + 1 < n and np.allclose(pts[j + 1] - pts[j], d, rtol=0, atol=1e-12):
                j += 1
            if not translation_is_free(self.hand, self.obj, pts[k], pts[j], rot, margin=margin):
                for a in range(k, j):
                    if j - k == 1 or not translation_is_free(self.hand, self.obj, pts[a],
                                                             pts[a + 1],
                                                             rot, margin=margin):
                        bad[a] = True
            k = j
        return bad

    def shortcut(self, pts: list[np.ndarray], rot, margin: float = 0.0) -> list[np.ndarray]:
        """Greedy shortcuts between polyline points, each checked exactly (with ``margin``)."""
        if len(pts) <= 2:
            return pts
        out = [pts[0]]
        i = 0
        last = len(pts) - 1
        while i < last:
            self._check_time()
            best = i + 1
            for cand in sorted({last, i + 32, i + 16, i + 8, i + 4, i + 2}, reverse=True):
                if i + 1 < cand <= last and translation_is_free(self.hand, self.obj, pts[i],
                                                                pts[cand],
                                                                rot, margin=margin):
                    best = cand
                    break
            out.append(pts[best])
            i = best
        return out

    # ---------------------------------------------------------------- orientations

    def optimise_orientation(self, q_init, leg: Leg, h: float, target: float):
        """Pattern search on SO(3) near ``q_init`` that maximises the leg's bottleneck."""
        self.stats.orientation_searches += 1
        best_q = normalize(q_init)
        best = self.leg_bottleneck(best_q, leg, h, want_path=False)
        evals = 1
        step = max(self.theta / 2, math.radians(2.0))
        limit = max(2 * self.theta, math.radians(10.0))
        v_best = np.zeros(3)
        dirs = np.concatenate([np.eye(3), -np.eye(3)])
        while step >= math.radians(1.0) and best[0] < target:
            improved = False
            cands = []
            for d in dirs:
                v = v_best + step * d
                if np.linalg.norm(v) <= limit:
                    cands.append(v)
            for v in cands:
                q = perturb(normalize(q_init), v)
                res = self.leg_bottleneck(q, leg, h, want_path=False)
                evals += 1
                if res[0] > best[0] + 1e-12:
                    best, best_q, v_best, improved = res, q, v, True
                    if best[0] >= target:
                        break
            if not improved:
                step /= 2
        self.stats.orientation_evals += evals
        self.stats.orientation_moves.append(math.degrees(float(np.linalg.norm(v_best))))
        return best_q, best

    # ---------------------------------------------------------------- rotations

    def rotation_ok(self, x, qa, qb) -> bool:
        self._check_time()
        key = (tuple(np.round(x, 12)), tuple(np.round(qa, 12)), tuple(np.round(qb, 12)))
        if key not in self._rot_cache:
            self._rot_cache[key] = rotation_is_free(self.hand, self.obj, x, qa, qb, max_evals=1500)
        return self._rot_cache[key]

    # ---------------------------------------------------------------- one leg

    def run_leg(self, q_prev, q_nominal, leg: Leg, optimise: bool):
        """
        Rotate ``q_prev → q`` at the leg's start, then translate to the goal.

        Returns ``(q, poses after the start)`` or ``None``.  ``q`` is ``q_nominal`` or, when
        the leg's bottleneck clearance is small there, an orientation near it with a wider
        passage (local orientation search).  When the passage is open at ``q_nominal``
        (bottleneck clearance >= 0 at the voxel centres) that orientation is tried first and
        the search runs only if its path cannot be checked; a closed passage is searched
        first.
        """
        self.stats.legs += 1
        h = self.h
        q_nominal = normalize(q_nominal)
        pre = self.leg_bottleneck(q_nominal, leg, h)
        search = optimise and pre[0] < self.good_clearance and not self.obj.is_sphere
        if not search or pre[0] >= 0:
            out = self._try_orientation(q_prev, q_nominal, leg, pre)
            if out is not None or not search:
                return out
            search_first = False
        else:
            search_first = True
        sub = self._narrow_part(pre, leg, h)
        q_opt, _ = self.optimise_orientation(q_nominal, sub, h, target=self.good_clearance)
        if rotation_angle(q_opt, q_nominal) > 0:
            full = self.leg_bottleneck(q_opt, leg, h)
            if full[0] > pre[0]:
                out = self._try_orientation(q_prev, q_opt, leg, full)
                if out is not None:
                    return out
        return self._try_orientation(q_prev, q_nominal, leg, pre) if search_first else None

    def _try_orientation(self, q_prev, q, leg: Leg, res):
        """
        Return the leg at orientation ``q`` (its :meth:`leg_bottleneck` is ``res``).

        Rotating there from ``q_prev`` at the leg's start: ``(q, poses)`` or ``None``.
        """
        if res[5] is None:
            return None
        turn = rotation_angle(q_prev, q) > 0
        if turn and not self.rotation_ok(leg.start, q_prev, q):
            self.stats.notes.append('rotation at a leg start failed')
            return None
        self.margins = []
        pts = self.plan_translation(q, leg, self.h, 0, res)
        if pts is None:
            return None
        pts = self.shortcut(pts, quat_to_matrix(q),
                            max(min(self.margins, default=0.0), 0.25 * self.h))
        poses = []
        if turn:
            poses.append((np.asarray(leg.start, float), q))
        poses.extend((p, q) for p in pts[1:])
        return q, poses

    @property
    def good_clearance(self) -> float:
        """Bottleneck clearance (m) at which a leg is not worth a local orientation search."""
        return 0.6 * self.h

    def _narrow_part(self, pre, leg: Leg, h: float) -> Leg:
        """
        Return the stretch of a leg's widest path around its bottleneck.

        Between roomy points.
        """
        tau, grid, f, start, goal, vox = pre
        if vox is None or len(vox) < 3:
            return leg
        vals = np.array([f[v] for v in vox])
        imin = int(np.argmin(vals))
        roomy = 2.5 * h
        lo = imin
        while lo > 0 and vals[lo] < roomy:
            lo -= 1
        hi = imin
        while hi < len(vox) - 1 and vals[hi] < roomy:
            hi += 1
        pts = grid.centre(np.asarray(vox[lo:hi + 1]))
        margin = 3 * h + self.rc * self.theta / 4
        return Leg(pts[0], pts[-1], pts.min(axis=0) - margin, pts.max(axis=0) + margin)

    # ---------------------------------------------------------------- the chain

    def snap(self, p) -> np.ndarray:
        """Return the point of the start pose's lattice (spacing ``h``) nearest to ``p``."""
        return self.x0 + np.round((np.asarray(p, float) - self.x0) / self.h) * self.h

    def straight_exit(self):
        """
        Return a checked straight translation out of the hand's bounding box, or ``None``.

        Return a straight translation at the start orientation from the start to outside the
        hand's bounding box (one of the 26 lattice directions, those pointing away from the
        hand's centre first), checked exactly: ``[(x0, q0), (x1, q0)]`` or ``None``.
        """
        rot = quat_to_matrix(self.q0)
        clear = reach_radius(self.obj) + self.hand.under_approximation + self.h
        centre = (self.hand_lo + self.hand_hi) / 2
        dirs = _OFFSETS26 / np.linalg.norm(_OFFSETS26, axis=1, keepdims=True)
        for d in dirs[np.argsort(-(dirs @ (self.x0 - centre)), kind='stable')]:
            self._check_time()
            # leave the box grown by `clear` through the first slab face along d
            with np.errstate(divide='ignore', invalid='ignore'):
                exits = np.where(d > 0, (self.hand_hi + clear - self.x0) / d,
                                 np.where(d < 0, (self.hand_lo - clear - self.x0) / d, np.inf))
            t = float(np.min(exits))
            if not math.isfinite(t) or t <= 0:
                continue
            x1 = self.x0 + t * d
            if final_pose_is_clear(self.hand, self.obj, x1) and \
                    translation_is_free(self.hand, self.obj, self.x0, x1, rot):
                return [(self.x0.copy(), self.q0.copy()), (x1, self.q0.copy())]
        return None

    def trivial_exit(self):
        """When the start pose is already clear of the hand: one short step away from it."""
        if not final_pose_is_clear(self.hand, self.obj, self.x0):
            return None
        centre = (self.hand_lo + self.hand_hi) / 2
        closest = np.clip(self.x0, self.hand_lo, self.hand_hi)
        away = self.x0 - closest
        if np.linalg.norm(away) == 0:
            away = self.x0 - centre
        if np.linalg.norm(away) == 0:
            away = np.array([0.0, 0.0, 1.0])
        step = self.x0 + away / np.linalg.norm(away) * self.h
        path = [(self.x0.copy(), self.q0.copy()), (step, self.q0.copy())]
        if verify_step(self.hand, self.obj, *path):
            return None
        return path

    def plan_chain(self, slices, reduced, vgrid: VoxelGrid, start_orientation: int,
                   start_label: int, n_witnesses: int = 3, ensure=None):
        """
        Return a checked escape path along the nominal chain of cells, or ``(None, why)``.

        ``slices`` may be a lazy store (see :func:`node_chain` for ``ensure``).
        """
        trivial = self.trivial_exit()
        if trivial is not None:
            return trivial, ''
        adjacency = [[] for _ in range(len(slices))]
        for i, j in np.asarray(reduced.edges).reshape(-1, 2):
            adjacency[int(i)].append(int(j))
            adjacency[int(j)].append(int(i))
        hops = node_chain(slices, adjacency, start_orientation, start_label, ensure)
        if hops is None:
            return None, 'no chain of free cells reaches the boundary'
        nodes = [(start_orientation, start_label)] + [(j, b) for j, b, _ in hops]
        masks = [_component_mask(slices[i], a, vgrid.shape) for i, a in nodes]
        # the orientation of each node: the nearest member of its class to the previous one
        witnesses = []
        for k in range(len(hops)):
            witnesses.append(_top_witnesses(masks[k] & masks[k + 1], vgrid, n_witnesses,
                                            self.rc / 2))
        x_start = self.x0
        poses = [(self.x0.copy(), self.q0.copy())]
        # depth-first over witness choices, but not exponentially: a bounded number of legs
        self.leg_limit = self.stats.legs + 2 * len(nodes) + 4
        result = self._descend(0, nodes, masks, witnesses, reduced, vgrid, x_start, self.q0,
                               self.q0, poses)
        if result is None:
            return None, 'the chain of cells could not be turned into a checked path'
        return result, ''

    def _descend(self, k, nodes, masks, witnesses, reduced, vgrid, x_cur, q_prev, q_nominal,
                 poses):
        """Legs ``k …`` of the chain from ``x_cur`` (depth-first over witness choices)."""
        self._check_time()
        if self.stats.legs >= self.leg_limit:
            return None
        last = k == len(nodes) - 1
        if last:
            box = self._leg_box(masks[k], vgrid, x_cur, None)
            leg = Leg(x_cur, None, *box)
            res = self.run_leg(q_prev, q_nominal, leg, optimise=True)
            if res is None:
                return None
            return poses + res[1]
        for w in witnesses[k]:
            if self.stats.legs >= self.leg_limit:
                return None
            w_pt = self.snap(vgrid.centre(w))
            box = self._leg_box(masks[k], vgrid, x_cur, w)
            leg = Leg(x_cur, w_pt, *box)
            res = self.run_leg(q_prev, q_nominal, leg, optimise=True)
            if res is None:
                continue
            q_leg, leg_poses = res
            j = nodes[k + 1][0]
            q_next = nearest_member(reduced, j, q_leg)
            out = self._descend(k + 1, nodes, masks, witnesses, reduced, vgrid, w_pt, q_leg,
                                q_next, poses + leg_poses)
            if out is not None:
                return out
        return None

    def _leg_box(self, mask: np.ndarray, vgrid: VoxelGrid, x_from, goal_voxel):
        """Search box of a leg: the nominal voxel path through ``mask`` grown by a margin."""
        start = vgrid.index_of(x_from)
        margin = 4 * self.h + 0.25 * self.rc
        if start is None:
            lo = np.asarray(vgrid.origin)
            return lo, lo + np.asarray(vgrid.shape) * vgrid.voxel_size
        m = mask.copy()
        m[start] = True
        goal = None
        if goal_voxel is not None:
            goal = np.zeros(mask.shape, dtype=bool)
            goal[tuple(goal_voxel)] = True
        path = bfs_voxels(m, start, goal, check=self._check_time)
        if path is None:
            pts = [np.asarray(x_from, float)]
            if goal_voxel is not None:
                pts.append(vgrid.centre(goal_voxel))
            pts = np.asarray(pts)
            return pts.min(axis=0) - self.rc, pts.max(axis=0) + self.rc
        pts = vgrid.centre(np.asarray(path))
        return pts.min(axis=0) - margin, pts.max(axis=0) + margin


def _planning_proxy(obj: ObjectShape) -> ObjectShape:
    """
    Return the object for clearance fields.

    Itself, or for many parts (a mesh) its convex hull (which contains it: planning around the hull
    is cautious; checks use the real parts).
    """
    if obj.is_sphere or len(obj.parts) <= 4:
        return obj
    from .geometry import ConvexPiece

    hull = ConvexPiece.from_points(np.concatenate([p.vertices for p in obj.parts]))
    return ObjectShape(obj.kind, obj.dimensions, (hull,), obj.circumradius, obj.inradius,
                       obj.symmetry, obj.source)


def _component_mask(s, label: int, shape) -> np.ndarray:
    """Voxels of one component of an orientation slice (label -1: the unbounded free space)."""
    mask = np.zeros(int(np.prod(shape)), dtype=bool)
    if label < 0:
        mask[:] = np.unpackbits(s.free_bits, count=mask.size).astype(bool)
        mask[s.bounded_index] = False
    else:
        mask[s.bounded_index[s.bounded_label == label]] = True
    return mask.reshape(shape)


def _top_witnesses(inter: np.ndarray, vgrid: VoxelGrid, k: int, spread: float):
    """Up to ``k`` voxels of ``inter`` with the largest distance transform, ``spread`` apart."""
    from scipy.ndimage import distance_transform_edt

    idx = np.argwhere(inter)
    if len(idx) == 0:
        return []
    lo = np.maximum(idx.min(axis=0) - 1, 0)
    hi = np.minimum(idx.max(axis=0) + 2, np.asarray(inter.shape))
    sub = inter[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    padded = np.pad(sub, 1)
    dt = distance_transform_edt(padded)[1:-1, 1:-1, 1:-1]
    order = np.argsort(-dt, axis=None)
    out: list[tuple[int, int, int]] = []
    cell = max(1, int(round(spread / vgrid.voxel_size)))
    for flat in order[: 20000]:
        v = np.array(np.unravel_index(flat, sub.shape)) + lo
        if not inter[tuple(v)]:
            break
        if all(np.max(np.abs(v - np.asarray(u))) >= cell for u in out):
            out.append(tuple(int(c) for c in v))
            if len(out) >= k:
                break
    return out


def node_chain(slices, adjacency, start_orientation: int, start_label: int, ensure=None):
    """
    Breadth-first search over (orientation, bounded label) nodes to infinity.

    Returns the hops ``[(orientation, label, witness_flat_voxel), …]`` after the start; the
    last hop has label -1 (an unbounded component of that orientation).  ``[]`` when the
    start itself is unbounded; ``None`` when infinity is unreachable.

    ``ensure(orientations)``, when given, is called before each BFS level with the
    neighbour orientations that level will look at (a lazy slice store evaluates them
    then, in one batch); ``slices[j] is None`` means orientation ``j`` is left out.
    """
    if start_label < 0:
        return []
    start = (start_orientation, start_label)
    parent = {start: None}
    level = [start]
    while level:
        if ensure is not None:
            ensure(sorted({j for i, _ in level for j in adjacency[i]}))
        nxt_level = []
        for i, a in level:
            si = slices[i]
            idx = si.bounded_index[si.bounded_label == a]
            for j in adjacency[i]:
                sj = slices[j]
                if sj is None:
                    continue
                lab = sj.label_at(idx)
                unbounded = (lab < 0) & sj.is_free(idx)
                if unbounded.any():
                    hops = [(j, -1, int(idx[np.argmax(unbounded)]))]
                    node = (i, a)
                    while parent[node] is not None:
                        prev, witness = parent[node]
                        hops.append((node[0], node[1], witness))
                        node = prev
                    return list(reversed(hops))
                for b in np.unique(lab[lab >= 0]):
                    nxt = (int(j), int(b))
                    if nxt not in parent:
                        parent[nxt] = ((i, a), int(idx[np.argmax(lab == b)]))
                        nxt_level.append(nxt)
        level = nxt_level
    return None
