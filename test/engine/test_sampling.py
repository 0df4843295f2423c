"""
The batched/compiled clearance kernels and the sampling-based escape search.

* The kernels (cage_ros.engine.clearance: compiled, and its numpy reference) compute the same
  clearance bound as the one-pose code of cage_ros.engine.escape, and the same translation test
  as the PairTable, on random poses of boxes, cylinders, cones and meshes against the
  paper hand and perturbed versions of it.
* Whatever the search returns passes both the engine's exact check (verify_path) and the
  independent dense checker of test/escape_oracle.py, which shares no code with the engine;
  an object the paper proves caged is never given a path.
"""

from __future__ import annotations

import math
import time

from cage_ros.engine import clearance as kernels
from cage_ros.engine import objects, orientations, rotations
from cage_ros.engine.clearance import pair_table
from cage_ros.engine.cobstacle import point_in_collision
from cage_ros.engine.escape import _bisect, _clearance, perturb, reach_radius, verify_path
from cage_ros.engine.query import check_cage
from cage_ros.engine.result import GridSpec, Verdict
from cage_ros.engine.rotations import quat_to_matrix, rotation_angle, slerp
from cage_ros.engine.sampling import EscapeSearch, hand_windows, Window, window_orientations
from cage_ros.model.hand import Hand
from escape_oracle import check_path, paper_hand_scene
import numpy as np
import pytest

PAPER_ANGLES = np.array([50.0, 40.0, 40.0, 40.0])


def scaled_hand(scale: float):
    hand = Hand.paper()
    return hand.geometry({n: v * scale for n, v in hand.default_positions().items()})


def l_bracket() -> objects.ObjectShape:
    """Return an L-shaped bracket 24 x 18 x 4 mm (the L polygon extruded), a closed mesh."""
    ring = np.array([[0, 0], [24, 0], [24, 6], [6, 6], [6, 18], [0, 18]], float) * 1e-3
    ring -= ring.mean(axis=0)
    bottom = np.c_[ring, np.full(6, -0.002)]
    top = np.c_[ring, np.full(6, 0.002)]
    tris = []
    for a, b, c in [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]:  # the L as four triangles
        tris.append([bottom[a], bottom[c], bottom[b]])
        tris.append([top[a], top[b], top[c]])
    for i in range(6):
        j = (i + 1) % 6
        tris.append([bottom[i], bottom[j], top[j]])
        tris.append([bottom[i], top[j], top[i]])
    return objects.from_triangles(np.array(tris), closed=True, source='L bracket')


def oracle_accepts(scene, path, start) -> tuple[bool, str]:
    """
    Run the independent dense check, step by step.

    Each step at the coarsest spacing that accepts it (2e-5, 2e-6, 2e-7 m: a grazing step needs
    fine samples), and the exit.
    """
    for k in range(len(path) - 1):
        for spacing in (2e-5, 2e-6, 2e-7):
            ok, why = check_path(scene, path[k:k + 2], start=start if k == 0 else None,
                                 spacing=spacing, require_exit=False)
            if ok:
                break
        if not ok:
            return False, f'step {k}: {why}'
    return check_path(scene, path[-2:], spacing=1.0, require_exit=True)[0] or \
        check_path(scene, path[-2:], spacing=2e-5, require_exit=True)


def random_poses(n, seed, spread=0.012):
    rng = np.random.default_rng(seed)
    xs = np.array([0.0, 0.0, 0.016]) + rng.normal(0, spread, (n, 3))
    qs = orientations.random_quaternions(n, rng)
    return xs, qs


OBJECTS = {
    'plate': objects.box((0.030, 0.030, 0.004)),
    'rod': objects.box((0.006, 0.006, 0.035)),
    'cylinder': objects.cylinder((0.024, 0.005)),
    'cone': objects.cone((0.02, 0.008)),
}


@pytest.mark.parametrize('name', sorted(OBJECTS))
@pytest.mark.parametrize('scale', [0.8, 1.0, 1.12])
def test_kernel_equals_the_one_pose_bound(name, scale):
    hand, obj = scaled_hand(scale), OBJECTS[name]
    xs, qs = random_poses(150, seed=int(scale * 100))
    rots = np.array([quat_to_matrix(q) for q in qs])
    ref = np.array([_clearance(hand, obj, x, r) for x,
                    r in zip(xs, rots)]) - hand.under_approximation
    k = kernels.kernel(hand, obj)
    assert np.allclose(k.clearances(xs, rots), ref, rtol=0, atol=1e-14)
    assert np.allclose(k.clearances(xs, qs), ref, rtol=0, atol=1e-14)  # quaternions
    assert np.allclose(k.clearances_numpy(xs, rots), ref, rtol=0, atol=1e-14)
    # the sign is the exact collision test
    for x, r, c in zip(xs[:40], rots[:40], ref[:40]):
        if abs(c) > 1e-12:
            assert (c <= 0) == point_in_collision(hand, obj, x, r)


def test_kernel_bounds_the_one_pose_code_for_a_mesh_object():
    hand, obj = scaled_hand(1.0), l_bracket()
    assert len(obj.parts) > 4  # the one-pose code takes its many-part path
    xs, qs = random_poses(60, seed=3)
    rots = np.array([quat_to_matrix(q) for q in qs])
    ref = np.array([_clearance(hand, obj, x, r) for x, r in zip(xs, rots)])
    got = kernels.kernel(hand, obj).clearances(xs, rots)
    # the one-pose code also takes the parts' bounding spheres (a second lower bound): the
    # kernel's half-space bound is never above it, and equal wherever the spheres do not help
    assert np.all(got <= ref + 1e-14)
    assert np.mean(np.abs(got - ref) <= 1e-14) > 0.5
    assert np.allclose(kernels.kernel(hand, obj).clearances_numpy(xs, rots), got, rtol=0,
                       atol=1e-14)
    assert np.all((got <= 0) == (ref <= 0))  # the same overlap test


@pytest.mark.parametrize('name', ['plate', 'cylinder'])
def test_segment_test_equals_the_pair_table(name):
    hand, obj = scaled_hand(1.0), OBJECTS[name]
    xs, qs = random_poses(200, seed=7)
    rng = np.random.default_rng(8)
    ends = xs + rng.normal(0, 0.01, xs.shape)
    k = kernels.kernel(hand, obj)
    hits = 0
    for xa, xb, q in zip(xs, ends, qs):
        r = quat_to_matrix(q)
        for grow in (1e-8, 5e-4):
            want = pair_table(hand, obj, r).segment_hits(xa, xb, grow)
            assert k.segment_hits(xa, xb, r, grow) == want
            assert k.segment_hits(xa, xb, q, grow) == want
            hits += want
    assert 0 < hits < 400  # both outcomes occur


def test_slerp_and_quaternion_matrices_match_the_engine():
    qa, qb = orientations.random_quaternions(2, 11)
    ts = np.linspace(0, 1, 9)
    got = rotations.slerp_many(qa, qb, ts)
    assert np.allclose(got, [slerp(qa, qb, t) for t in ts], atol=1e-15)
    assert np.allclose(rotations.quat_to_matrix(got), [quat_to_matrix(q) for q in got], atol=1e-15)


def test_batched_bisection_proves_what_the_sequential_one_proves():
    """
    The two rotation checks decide alike, and the dense check agrees.

    motion_is_free (breadth first, batched) and escape._bisect (depth first) decide the
    same rotations, and what they call free the independent dense check calls free.
    """
    hand, obj = scaled_hand(1.0), objects.box((0.008, 0.010, 0.012))
    scene = paper_hand_scene(PAPER_ANGLES, half=np.asarray(obj.dimensions) / 2)
    xs, qs = random_poses(40, seed=21, spread=0.006)
    rng = np.random.default_rng(22)
    k = kernels.kernel(hand, obj)
    agree = free = 0
    for x, qa in zip(xs, qs):
        v = rng.normal(size=3)
        v *= math.radians(rng.uniform(5, 150)) / np.linalg.norm(v)
        qb = perturb(qa, v)
        reach = reach_radius(obj) * rotation_angle(qa, qb) * (1 + 1e-9) + 1e-15
        batched = kernels.motion_is_free(
            lambda ts: k.clearances(np.repeat(x[None], len(ts), 0),
                                    rotations.slerp_many(qa, qb, ts)), reach)
        sequential = _bisect(lambda t: _clearance(hand, obj, x, quat_to_matrix(slerp(qa, qb, t))),
                             reach)
        agree += batched == sequential
        if batched:
            free += 1
            for spacing in (2e-5, 2e-6, 2e-7):  # a grazing motion needs fine samples
                ok, why = check_path(scene, [(x, qa), (x, qb)], spacing=spacing,
                                     require_exit=False)
                if ok:
                    break
            assert ok, why
    assert agree >= 39 and 3 <= free <= 37


# ---------------------------------------------------------------------- the search

SCENES = [  # (hand scale, object, position, orientation seed): each escapes only by turning
    (1.09, 'plate', (0.0, 0.0, 0.016), 3),
    (0.91, 'plate', (0.001, -0.001, 0.015), 5),
    (1.13, 'rod', (0.0, 0.0, 0.018), 7),
    (0.95, 'cylinder', (0.0, 0.001, 0.016), 9),
]


def _start(hand, obj, position, seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        q = orientations.random_quaternions(1, rng)[0]
        if not point_in_collision(hand, obj, np.asarray(position), quat_to_matrix(q)):
            return q
    pytest.skip('no collision-free start orientation')  # pragma: no cover


@pytest.mark.parametrize('scale,name,position,seed', SCENES)
def test_search_paths_pass_the_independent_check(scale, name, position, seed):
    hand, obj = scaled_hand(scale), OBJECTS[name]
    x0 = np.asarray(position, float)
    q0 = _start(hand, obj, x0, seed)
    search = EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 60.0, seed=1)
    path = search.run()
    assert path is not None, search.stats.summary()
    ok, why = verify_path(hand, obj, path, start=(x0, q0))
    assert ok, why
    if name in ('plate', 'rod'):  # the oracle models boxes
        scene = paper_hand_scene(PAPER_ANGLES * scale, half=np.asarray(obj.dimensions) / 2)
        ok, why = oracle_accepts(scene, path, (x0, q0))
        assert ok, why


def test_search_is_reproducible_and_resumable():
    hand, obj = scaled_hand(1.13), OBJECTS['rod']
    x0 = np.array([0.0, 0.0, 0.018])
    q0 = _start(hand, obj, x0, 7)
    a = EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 60, seed=4, max_nodes=40).run()
    b = EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 60, seed=4, max_nodes=40).run()
    assert (a is None) == (b is None)
    if a is not None:
        assert all(np.array_equal(p[0], r[0]) and np.array_equal(p[1], r[1]) for p, r in zip(a, b))
    # an expired deadline returns at once, and a later run goes on with the same tree
    s = EscapeSearch(hand, obj, x0, q0, time.perf_counter() - 1, seed=4)
    assert s.run() is None and s.stats.nodes <= 1
    assert s.run(time.perf_counter() + 60) is not None
    assert s.stats.nodes > 1


def test_search_finds_nothing_for_the_caged_paper_cube():
    hand, obj = scaled_hand(1.0), objects.box((0.02, 0.02, 0.02))
    x0, q0 = np.array([0.0, 0.0, 0.015]), np.array([0.0, 0.0, 0.0, 1.0])
    search = EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 1.5, seed=0)
    assert search.run() is None
    assert search.stats.nodes > 10  # it did search


def test_search_refuses_spheres_and_a_colliding_start():
    hand = scaled_hand(1.0)
    with pytest.raises(ValueError):
        EscapeSearch(hand, objects.sphere((0.005,)), np.zeros(3), np.array([0, 0, 0, 1.0]), 0.0)
    obj = OBJECTS['plate']
    x0, q0 = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0])  # through the palm
    assert point_in_collision(hand, obj, x0, quat_to_matrix(q0))
    assert EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 5).run() is None


def test_certified_mode_finds_the_turning_escape_quickly():
    """
    A plate in a slightly opened paper hand.

    No straight exit, the inscribed ball escapes; certified mode answers ESCAPES through the
    search, and its path passes the oracle.
    """
    hand, obj = scaled_hand(0.91), OBJECTS['plate']
    x0 = np.array([0.001, -0.001, 0.015])
    q0 = _start(hand, obj, x0, 5)
    res = check_cage(hand, obj, x0, q0, GridSpec(0.001, 0.1, 4608), mode='certified',
                     time_budget=20)
    assert res.verdict == Verdict.ESCAPES and res.certified, res.detail
    assert 'sampling-based search' in res.detail and 'straight escape' in res.detail
    ok, why = verify_path(hand, obj, res.escape_path, start=(x0, q0))
    assert ok, why
    scene = paper_hand_scene(PAPER_ANGLES * 0.91, half=np.asarray(obj.dimensions) / 2)
    ok, why = oracle_accepts(scene, res.escape_path, (x0, q0))
    assert ok, why


# ------------------------------------------------------------------ the hand's windows

def test_windows_of_the_paper_hand_are_its_eight_gaps():
    """
    Seen from the cage's centre.

    The paper hand's widest ways out are the eight gaps between neighbouring fingers: one window
    per gap, its direction in the gap's sector (azimuth 22.5° + k·45°, within 6°), the narrow way
    across the gap (nearly ⊥ the bisector plane) and ⊥ the way out.
    """
    hand = scaled_hand(1.0)
    lo, hi = hand.bounds()
    windows = hand_windows(hand, [(lo + hi) / 2], 0.012)
    assert len(windows) == 8
    sectors = set()
    for w in windows:
        az = math.degrees(math.atan2(w.direction[1], w.direction[0])) % 360.0
        k = round((az - 22.5) / 45.0) % 8
        assert abs((az - 22.5 - 45.0 * k + 180.0) % 360.0 - 180.0) < 6.0, az
        sectors.add(k)
        bisector_normal = np.array([-math.sin(math.radians(22.5 + 45 * k)),
                                    math.cos(math.radians(22.5 + 45 * k)), 0.0])
        assert abs(float(w.narrow @ bisector_normal)) > 0.8, (w.narrow, bisector_normal)
        assert abs(float(w.narrow @ w.direction)) < 1e-9
        assert w.room > 0.006  # half the gap, less the cloud's coarseness
    assert sectors == set(range(8))


def test_window_orientations_turn_the_thin_side_across_the_gap():
    obj = objects.box((0.020, 0.004, 0.030))  # thinnest along y, longest along z
    d = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    n = np.array([0.0, 0.0, 1.0])
    w = Window(np.zeros(3), d, np.zeros(3), 0.005, n)
    first, second = (quat_to_matrix(q) for q in window_orientations(obj, w))
    for m in (first, second):
        assert np.allclose(m @ m.T, np.eye(3), atol=1e-12) and np.linalg.det(m) > 0
        assert abs(float(m[:, 1] @ n)) > 1 - 1e-12  # the 4 mm axis across the gap
    assert abs(float(first[:, 2] @ d)) > 1 - 1e-12   # the 30 mm axis along the way out
    assert abs(float(second[:, 0] @ d)) > 1 - 1e-12  # or the 20 mm one


@pytest.mark.parametrize('edge', [0.0160, 0.0164])
def test_search_finds_the_face_on_escape_of_near_critical_cubes(edge):
    """
    Cubes just under the paper hand's widest gap (16.619 mm) escape only face-on through a gap.

    Turned to within a fraction of a degree: the window poses find it, and the path passes the
    exact check and the independent dense oracle. (Node-count bound, not time.)
    """
    hand, obj = scaled_hand(1.0), objects.box((edge,) * 3)
    x0, q0 = np.array([0.0002, -0.0003, 0.0181]), np.array([0.0, 0.0, 0.0, 1.0])
    assert not point_in_collision(hand, obj, x0, quat_to_matrix(q0))
    search = EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 120.0, seed=0, max_nodes=3000)
    path = search.run()
    assert path is not None, search.stats.summary()
    assert search.stats.windows >= 1
    ok, why = verify_path(hand, obj, path, start=(x0, q0))
    assert ok, why
    scene = paper_hand_scene(PAPER_ANGLES, half=np.full(3, edge / 2))
    ok, why = oracle_accepts(scene, path, (x0, q0))
    assert ok, why


def test_windows_do_not_open_the_caged_cube():
    """
    The 17 mm cube cannot pass any gap.

    Window poses have no room (none is kept) and the search finds no path.
    """
    hand, obj = scaled_hand(1.0), objects.box((0.017,) * 3)
    x0, q0 = np.array([0.0, 0.0, 0.0181]), np.array([0.0, 0.0, 0.0, 1.0])
    search = EscapeSearch(hand, obj, x0, q0, time.perf_counter() + 60.0, seed=0, max_nodes=800)
    assert search.run() is None
    assert search.window_poses is not None and search.stats.windows == 0
