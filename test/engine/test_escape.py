"""
The escape-path checker (cage_ros.engine.escape.verify_path) and planner primitives.

The checker is what an ESCAPES certificate rests on, so it is tested against hand-made
motions whose answer is known, and against the independent dense checker of
escape_oracle.py (shared with test_certify.py) on random motions: whatever the engine
accepts, the oracle must accept too.
"""

import math

from cage_ros.engine import objects
from cage_ros.engine.escape import (
    clearance,
    clearance_field,
    CONTACT_TOL,
    local_grid,
    rotation_is_free,
    translation_is_free,
    verify_path,
    verify_step,
    widest_path,
)
from cage_ros.engine.geometry import ConvexPiece, HandGeometry
from cage_ros.engine.rotations import quat_to_matrix, rotation_angle, slerp
from cage_ros.model.hand import Hand
from escape_oracle import check_path, paper_hand_scene
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import numpy as np
import pytest

ID = np.array([0.0, 0.0, 0.0, 1.0])


def yaw(deg):
    a = math.radians(deg)
    return np.array([0.0, 0.0, math.sin(a / 2), math.cos(a / 2)])


def axis_quat(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = math.radians(deg)
    return np.concatenate([axis * math.sin(a / 2), [math.cos(a / 2)]])


@pytest.fixture(scope='module')
def paper():
    return Hand.paper().geometry()


def one_segment(a, b, under=0.0):
    return HandGeometry((ConvexPiece.segment(np.asarray(a, float), np.asarray(b, float)),),
                        under_approximation=under)


def oracle_ok(scene, path, start=None, require_exit=True):
    """Ask the oracle at decreasing sample spacing (a near-contact path needs a fine one)."""
    why = ''
    for spacing in (2e-5, 2e-6, 2e-7):
        ok, why = check_path(scene, path, start=start, spacing=spacing, require_exit=require_exit)
        if ok:
            return True, ''
    return False, why


# ------------------------------------------------------------------ known answers

def test_translation_through_a_segment_is_rejected():
    hand = one_segment([0, -0.05, 0], [0, 0.05, 0])   # a rod along y at x = z = 0
    cube = objects.box([0.01] * 3)
    r = np.eye(3)
    assert not translation_is_free(hand, cube, [-0.02, 0, 0], [0.02, 0, 0], r)
    # passing above the rod with 1 mm to spare is free, passing 1 mm into it is not
    assert translation_is_free(hand, cube, [-0.02, 0, 0.006], [0.02, 0, 0.006], r)
    assert not translation_is_free(hand, cube, [-0.02, 0, 0.004], [0.02, 0, 0.004], r)
    # touching counts as a collision
    assert not translation_is_free(hand, cube, [-0.02, 0, 0.005], [0.02, 0, 0.005], r)
    # a margin demands clearance
    assert not translation_is_free(hand, cube, [-0.02, 0, 0.006], [0.02, 0, 0.006], r,
                                   margin=0.0015)


def test_rotation_with_free_ends_but_a_colliding_middle_is_rejected():
    # a cube of half-edge 5 mm turning about z by 90°: its corners sweep out to 7.07 mm.
    # A vertical rod at distance 6 mm on the x axis misses the cube at 0° and at 90° but a
    # corner hits it at 45°.
    hand = one_segment([0.006, 0.0, -0.02], [0.006, 0.0, 0.02])
    cube = objects.box([0.01] * 3)
    x = np.zeros(3)
    assert clearance(hand, cube, x, quat_to_matrix(ID)) > 0.0009
    assert clearance(hand, cube, x, quat_to_matrix(yaw(90))) > 0.0009
    assert not rotation_is_free(hand, cube, x, ID, yaw(90))
    # with the rod at 7.5 mm the whole turn is free
    hand2 = one_segment([0.0075, 0.0, -0.02], [0.0075, 0.0, 0.02])
    assert rotation_is_free(hand2, cube, x, ID, yaw(90))


def test_verify_path_rejects_malformed_paths(paper):
    cube = objects.box([0.01] * 3)
    start = (np.array([0.0, 0.0, 0.015]), ID)
    out = (np.array([0.0, 0.0, 0.08]), ID)      # straight up through the fingertips' gap?
    far = (np.array([0.08, 0.0, 0.015]), ID)
    assert verify_path(paper, cube, [start])[0] is False
    # position and orientation change in one step
    ok, why = verify_path(paper, cube, [start, (far[0], yaw(10))])
    assert not ok and 'at once' in why
    # a non-unit quaternion
    ok, why = verify_path(paper, cube, [start, (start[0], ID * 1.01)])
    assert not ok and 'non-unit' in why
    # last pose inside the hand's bounding box
    ok, why = verify_path(paper, cube, [start, (np.array([0.0, 0.0, 0.02]), ID)])
    assert not ok and 'bounding box' in why
    # not from the given start pose
    ok, why = verify_path(paper, cube, [out, (np.array([0.0, 0.0, 0.1]), ID)], start=start)
    assert not ok and 'start' in why
    # through the fingers: collides
    ok, why = verify_path(paper, cube, [start, far])
    assert not ok and 'collides' in why
    del out


def test_first_pose_inside_a_closed_mesh_is_rejected():
    # a hollow-looking closed mesh cube (only its surface triangles are parts) around a
    # short rod: the rod is inside the solid object, nothing touches the surface
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * 0.01
    from scipy.spatial import ConvexHull

    tris = corners[ConvexHull(corners).simplices]
    mesh = objects.from_triangles(tris, closed=True)
    hand = one_segment([-0.002, 0, 0], [0.002, 0, 0])
    path = [(np.zeros(3), ID), (np.array([0.0, 0.0, 0.2]), ID)]
    assert clearance(hand, mesh, np.zeros(3), np.eye(3)) > 0.005  # surfaces far apart
    ok, why = verify_path(hand, mesh, path)
    assert not ok and 'first pose' in why


def test_under_approximation_is_demanded_as_clearance():
    cube = objects.box([0.01] * 3)
    path = [(np.array([-0.03, 0.0, 0.0055]), ID), (np.array([0.03, 0.0, 0.0055]), ID)]
    # the rod lies at z = 0: the cube's bottom passes 0.5 mm above it
    exact = one_segment([0, -0.05, 0], [0, 0.05, 0])
    assert verify_path(exact, cube, path)[0]
    # if the true rod may be up to 0.6 mm thicker than its segment, that is not proved
    fat = one_segment([0, -0.05, 0], [0, 0.05, 0], under=0.0006)
    assert not verify_path(fat, cube, path)[0]
    thin = one_segment([0, -0.05, 0], [0, 0.05, 0], under=0.0004)
    assert verify_path(thin, cube, path)[0]


def test_final_pose_must_clear_the_bounding_box_by_the_circumradius():
    hand = one_segment([0, 0, 0], [0.01, 0, 0])
    cube = objects.box([0.01] * 3)
    rc = cube.circumradius
    start = (np.array([0.0, 0.0, 0.01]), ID)
    near = (np.array([0.0, 0.0, rc * 0.99]), ID)
    clear = (np.array([0.0, 0.0, rc * 1.01]), ID)
    assert not verify_path(hand, cube, [start, near])[0]
    assert verify_path(hand, cube, [start, clear])[0]


def test_sphere_translation_and_rotation():
    hand = one_segment([0, -0.05, 0], [0, 0.05, 0])
    ball = objects.sphere([0.005])
    assert not translation_is_free(hand, ball, [-0.02, 0, 0.004], [0.02, 0, 0.004], np.eye(3))
    assert translation_is_free(hand, ball, [-0.02, 0, 0.0051], [0.02, 0, 0.0051], np.eye(3))
    assert rotation_is_free(hand, ball, [0, 0, 0.0051], ID, yaw(170))
    assert not verify_step(hand, ball, ([0, 0, 0.0051], ID), ([0, 0, 0.0051], yaw(170)))


def test_slerp_and_angles():
    qa, qb = yaw(10), axis_quat([1, 1, 0], 70)
    phi = rotation_angle(qa, qb)
    for t in (0.0, 0.25, 0.5, 1.0):
        q = slerp(qa, qb, t)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        assert rotation_angle(qa, q) == pytest.approx(t * phi, abs=1e-9)
    assert rotation_angle(qa, -qa) == 0.0
    assert rotation_angle(ID, yaw(1e-9)) == pytest.approx(math.radians(1e-9), rel=1e-6)


# ------------------------------------------------------------------ planner primitives

def test_clearance_field_is_a_lower_bound(paper):
    cube = objects.box([0.015] * 3)
    rot = quat_to_matrix(axis_quat([1, 2, 3], 35))
    grid, _ = local_grid([0.0, 0.0, 0.015], 0.002, [-0.03, -0.03, -0.005], [0.03, 0.03, 0.04])
    f = clearance_field(paper, cube, rot, grid, cap=0.004)
    rng = np.random.default_rng(3)
    for _ in range(40):
        idx = tuple(int(rng.integers(0, s)) for s in grid.shape)
        c = clearance(paper, cube, grid.centre(idx), rot)
        assert f[idx] == pytest.approx(min(c, 0.004), abs=1e-12)


def test_widest_path_prefers_the_wider_gap():
    f = np.full((30, 12, 3), -1.0)
    f[:, 0] = f[:, -1] = 1.0           # two corridors along x
    f[14:16, 0] = 0.2                  # a narrow spot in the first
    f[14:16, -1] = 0.5                 # a wider one in the second
    f[0, :] = f[-1, :] = 1.0           # joined at both ends
    goal = np.zeros(f.shape, bool)
    goal[-1, 5, 1] = True
    tau, path = widest_path(f, (0, 5, 1), goal)
    assert tau == 0.5
    assert all(f[v] >= 0.5 for v in path)


# ------------------------------------------------------------------ engine vs oracle

def test_oracle_catches_collisions(paper):
    half = [0.0075] * 3
    scene = paper_hand_scene(half=half)
    start = (np.array([0.0, 0.0, 0.015]), ID)
    through = [start, (np.array([0.06, 0.0, 0.015]), ID)]   # straight through a finger
    assert not check_path(scene, through)[0]
    assert not verify_path(paper, objects.box([0.015] * 3), through)[0]


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(-0.012, 0.012), st.floats(-0.012, 0.012), st.floats(0.008, 0.03),
       st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 60),
       st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01),
       st.booleans(), st.floats(0.006, 0.014))
def test_whatever_the_engine_accepts_the_oracle_accepts(x, y, z, ax, ay, az, deg, dx, dy, dz,
                                                        rotate, edge):
    hand = Hand.paper().geometry()
    cube = objects.box([edge] * 3)
    scene = paper_hand_scene(half=[edge / 2] * 3)
    axis = np.array([ax, ay, az])
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    p0 = np.array([x, y, z])
    q0 = axis_quat(axis, 17.0)
    if rotate:
        step = [(p0, q0), (p0, axis_quat(axis, 17.0 + deg))]
    else:
        step = [(p0, q0), (p0 + [dx, dy, dz], q0)]
    if clearance(hand, cube, p0, quat_to_matrix(q0)) <= CONTACT_TOL:
        return
    if verify_step(hand, cube, *step) == '':
        ok, why = oracle_ok(scene, step, require_exit=False)
        assert ok, why
