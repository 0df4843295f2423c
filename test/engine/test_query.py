"""
The caging check in the paper's nominal mode.

The paper's cases, analytic cases, invariances and refusals. (Certified mode: test_certify.py.)
"""

import math

from cage_ros.engine import objects
from cage_ros.engine.query import check_cage, estimate_memory, make_voxel_grid
from cage_ros.engine.result import BASE_MEMORY, GridSpec, QueryError, Verdict
from cage_ros.engine.rotations import quat_to_matrix
from cage_ros.model.hand import Hand
import numpy as np
import pytest

START = [0.0, 0.0, 0.015]
IDENTITY = [0.0, 0.0, 0.0, 1.0]
G576 = GridSpec(orientations=576)


@pytest.fixture(scope='module')
def paper():
    return Hand.paper().geometry()


@pytest.fixture(scope='module')
def open_hand():
    hand = Hand.paper()
    return hand.geometry({name: 0.0 for name in hand.joint_names})


def nominal(geometry, obj, position=START, orientation=IDENTITY, grid=G576):
    return check_cage(geometry, obj, position, orientation, grid=grid, mode='nominal')


def yaw(angle):
    return [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)]


def test_paper_20mm_cube_is_caged(paper):
    r = nominal(paper, objects.box([0.020] * 3))
    assert r.verdict == Verdict.CAGED and not r.certified
    assert r.free_components >= 2  # the caged pocket and the outside
    # the pocket lies inside the basket: well below its bounding cylinder's volume
    basket = math.pi * 0.0217 ** 2 * 0.039
    assert 0 < r.caged_volume < basket
    assert r.caged_voxels is not None and len(r.caged_voxels) == round(r.caged_volume / 1e-9)
    assert np.all(np.linalg.norm(r.caged_voxels[:, :2], axis=1) < 0.0217)
    assert r.orientations_evaluated == 20  # 576 samples reduced by the cube's 24 rotations
    assert r.orientation_samples == 480 and r.voxel_size == 0.001


def test_paper_15mm_cube_escapes(paper):
    r = nominal(paper, objects.box([0.015] * 3))
    assert r.verdict == Verdict.ESCAPES and r.caged_volume == 0.0


def test_paper_cases_at_4608(paper):
    g = GridSpec(orientations=4608)
    assert nominal(paper, objects.box([0.020] * 3), grid=g).verdict == Verdict.CAGED
    assert nominal(paper, objects.box([0.015] * 3), grid=g).verdict == Verdict.ESCAPES


# The widest gap a sphere can pass: between two vertical second links 0.0166179 m apart,
# i.e. a passing radius of 0.0083 m.  Nominal voxels are 1 mm, so test well clear of it.
@pytest.mark.parametrize('radius,expected', [(0.0065, Verdict.ESCAPES), (0.0075, Verdict.ESCAPES),
                                             (0.0095, Verdict.CAGED), (0.0105, Verdict.CAGED)])
def test_sphere_on_both_sides_of_the_passing_size(paper, radius, expected):
    assert nominal(paper, objects.sphere([radius])).verdict == expected


def test_open_hand_lets_everything_escape(open_hand):
    for obj in (objects.box([0.020] * 3), objects.sphere([0.010]), objects.cylinder([0.02, 0.006]),
                objects.box([0.03, 0.01, 0.005])):
        assert nominal(open_hand, obj,
                       position=[0.0, 0.0, 0.02]).verdict == Verdict.ESCAPES, obj.source


def test_too_large_object_is_in_collision(paper):
    r = nominal(paper, objects.box([0.05] * 3))
    assert r.verdict == Verdict.IN_COLLISION and r.free_components == 0


def test_rotating_the_query_by_45_degrees_about_z_changes_nothing(paper):
    """The hand is 8-fold symmetric: a 45° yaw maps finger k onto finger k+1."""
    for size in (0.020, 0.015):
        obj = objects.box([size] * 3)
        q0 = [0.0, 0.0, math.sin(0.15), math.cos(0.15)]
        a = nominal(paper, obj, orientation=q0)
        r45 = quat_to_matrix(yaw(math.pi / 4))
        pos = r45 @ np.array([0.001, 0.0005, 0.015])
        b1 = nominal(paper, obj, position=[0.001, 0.0005, 0.015], orientation=q0)
        q_rot = _quat_mul(yaw(math.pi / 4), q0)
        b2 = nominal(paper, obj, position=pos, orientation=q_rot)
        assert a.verdict == b1.verdict == b2.verdict


def test_moving_hand_and_object_together_changes_nothing(paper):
    angle = 0.7
    rot = quat_to_matrix([math.sin(angle / 2) / math.sqrt(3)] * 3 + [math.cos(angle / 2)])
    shift = np.array([0.12, -0.05, 0.3])
    moved = paper.transformed(rot, shift)
    q_total = _quat_mul([math.sin(angle / 2) / math.sqrt(3)] * 3 + [math.cos(angle / 2)], IDENTITY)
    for size, expected in ((0.020, Verdict.CAGED), (0.015, Verdict.ESCAPES)):
        obj = objects.box([size] * 3)
        r = nominal(moved, obj, position=rot @ np.array(START) + shift, orientation=q_total,
                    grid=GridSpec(orientations=576, box_size=0.12))
        assert r.verdict == expected


def test_symmetry_reduction_matches_the_unreduced_answer(paper):
    """The cube's 24-fold reduction gives the same verdict as treating it as asymmetric."""
    cube = objects.box([0.020] * 3)
    plain = objects.ObjectShape('box', cube.dimensions, cube.parts, cube.circumradius,
                                cube.inradius,
                                np.array([[0.0, 0.0, 0.0, 1.0]]), 'cube without symmetry')
    a = nominal(paper, cube, grid=GridSpec(orientations=72, voxel_size=0.002))
    b = nominal(paper, plain, grid=GridSpec(orientations=72, voxel_size=0.002))
    assert b.orientations_evaluated == 72 > a.orientations_evaluated
    assert a.verdict == b.verdict


def test_refusals(paper):
    cube = objects.box([0.02] * 3)
    with pytest.raises(QueryError, match='unit'):
        check_cage(paper, cube, START, [0, 0, 0, 2.0], mode='nominal')
    with pytest.raises(QueryError, match='finite'):
        check_cage(paper, cube, START, [0, 0, float('nan'), 1.0], mode='nominal')
    with pytest.raises(QueryError, match='outside the position box'):
        check_cage(paper, cube, [1.0, 0, 0], IDENTITY, mode='nominal')
    with pytest.raises(QueryError, match='orientations must be one of'):
        check_cage(paper, cube, START, IDENTITY, grid=GridSpec(orientations=100), mode='nominal')
    with pytest.raises(QueryError, match='mode'):
        check_cage(paper, cube, START, IDENTITY, mode='guess')
    with pytest.raises(QueryError, match='voxel_size'):
        check_cage(paper, cube, START, IDENTITY, grid=GridSpec(voxel_size=-1.0), mode='nominal')
    with pytest.raises(QueryError, match=r'needs about .*GiB'):
        check_cage(paper, cube, START, IDENTITY, grid=GridSpec(voxel_size=0.0001, box_size=0.1),
                   mode='nominal', memory_budget=1024 ** 3)


def test_memory_estimate_grows_with_the_grid(paper):
    cube = objects.box([0.02] * 3)
    small = estimate_memory(make_voxel_grid(paper, cube, GridSpec(voxel_size=0.002)),
                            20) - BASE_MEMORY
    large = estimate_memory(make_voxel_grid(paper, cube, GridSpec(voxel_size=0.001)),
                            20) - BASE_MEMORY
    assert 7 < large / small < 9  # 8x the voxels
    more = estimate_memory(make_voxel_grid(paper, cube, GridSpec(voxel_size=0.001)),
                           200) - BASE_MEMORY
    assert more > large


def test_auto_box_is_the_smallest_sound_box(paper):
    cube = objects.box([0.02] * 3)
    g = make_voxel_grid(paper, cube, GridSpec(box_size=None))
    lo, hi = paper.bounds()
    assert g.contains_box(lo - cube.circumradius, hi + cube.circumradius)
    assert g.edge_length < np.max(hi - lo) + 2 * cube.circumradius + 3 * g.voxel_size
    r = nominal(paper, cube, grid=GridSpec(box_size=None))
    assert r.verdict == Verdict.CAGED


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz]


def test_region_of_interest_gives_the_same_components(paper):
    """Labelling only the region around the hand changes no bounded component."""
    from cage_ros.engine import orientations
    from cage_ros.engine.nominal import evaluate_all
    from cage_ros.engine.query import region_of_interest

    cube = objects.box([0.020] * 3)
    box = make_voxel_grid(paper, cube, GridSpec(voxel_size=0.002))
    roi = region_of_interest(paper, cube, box, START)
    assert roi.size < box.size
    red = orientations.reduce(orientations.grid(576), cube.symmetry)
    g_full, s_full = evaluate_all(paper, cube, box, red)
    g_roi, s_roi = evaluate_all(paper, cube, roi, red)
    assert g_full.component_count() == g_roi.component_count()
    shift = np.round((np.asarray(roi.origin) - box.origin) / box.voxel_size).astype(int)
    for a, b in zip(s_full, s_roi):
        assert a.n_bounded == b.n_bounded
        full_voxels = np.stack(np.unravel_index(a.bounded_index, box.shape), axis=1)
        roi_voxels = np.stack(np.unravel_index(b.bounded_index, roi.shape), axis=1) + shift
        assert np.array_equal(np.sort(np.ravel_multi_index(full_voxels.T, box.shape)),
                              np.sort(np.ravel_multi_index(roi_voxels.T, box.shape)))


def test_parallel_evaluation_equals_serial(paper):
    from cage_ros.engine import orientations
    from cage_ros.engine.parallel import evaluate_slices

    cube = objects.box([0.015] * 3)
    box = make_voxel_grid(paper, cube, GridSpec(voxel_size=0.002))
    rots = quat_to_matrix(orientations.grid(72).quaternions[:24])
    serial = evaluate_slices(paper, cube, box, rots, workers=1)
    parallel = evaluate_slices(paper, cube, box, rots, workers=2)
    for a, b in zip(serial, parallel):
        assert np.array_equal(a.free_bits, b.free_bits)
        assert np.array_equal(a.bounded_index, b.bounded_index)
        assert a.n_bounded == b.n_bounded and a.has_unbounded == b.has_unbounded


def test_pose_only_change_reuses_the_evaluation(paper):
    """
    A second query that differs only in the start pose is answered from the cached C-obstacle.

    With the same verdict as a fresh computation.
    """
    from cage_ros.engine.nominal import clear_cache

    cube = objects.box([0.020] * 3)
    g = GridSpec(orientations=576, voxel_size=0.002)
    clear_cache()
    first = nominal(paper, cube, grid=g)
    moved = [0.001, -0.001, 0.016]
    cached = nominal(paper, cube, position=moved, grid=g)
    clear_cache()
    fresh = nominal(paper, cube, position=moved, grid=g)
    assert first.verdict == Verdict.CAGED
    assert cached.verdict == fresh.verdict and cached.free_components == fresh.free_components
    assert cached.caged_volume == fresh.caged_volume
    # the other hand posture is not served from the cache
    open_hand = Hand.paper().geometry({j: 0.0 for j in Hand.paper().joint_names})
    assert nominal(open_hand, cube, position=[0.0, 0.0, 0.02], grid=g).verdict == Verdict.ESCAPES
