"""
Certified verdicts on the paper's hand.

The paper's cases within the default budget, a sweep of cube sizes, spheres on both sides of the
analytic passing size, and random postures against a much finer nominal computation.

Every escape path the engine returns is re-checked by the independent dense checker of
escape_oracle.py (its own hand model built from docs/MISSION.md, Liang–Barsky and
separating-axis tests, inflated by the largest motion between samples).
"""

import math
import time

from cage_ros.engine import objects
from cage_ros.engine.escape import verify_path
from cage_ros.engine.query import check_cage
from cage_ros.engine.result import GridSpec, Verdict
from cage_ros.model.hand import Hand
from escape_oracle import check_path, paper_hand_scene
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import numpy as np
import pytest

START = np.array([0.0, 0.0, 0.015])
ID = np.array([0.0, 0.0, 0.0, 1.0])
#: the second links stand at this distance from the axis; neighbouring ones are 45° apart
LINK2_RADIUS = 0.014 + 0.012 * math.cos(math.radians(50))
#: the widest gap in the paper's hand: between two neighbouring (vertical) second links
GAP = 2 * LINK2_RADIUS * math.sin(math.pi / 8)
TIMINGS: dict = {}


@pytest.fixture(scope='module')
def paper():
    return Hand.paper().geometry()


def certified(hand, obj, position=START, orientation=ID, grid=GridSpec(), **kw):
    return check_cage(hand, obj, position, orientation, grid=grid, mode='certified', **kw)


def assert_path_checked(result, scene, start=(START, ID)):
    """Check that the path starts at the start pose and passes the independent checker."""
    path = result.escape_path
    assert len(path) >= 2
    assert np.array_equal(path[0][0], start[0])
    why = ''
    for spacing in (2e-5, 2e-6, 2e-7):  # a path that grazes an obstacle needs fine samples
        ok, why = check_path(scene, path, start=start, spacing=spacing)
        if ok:
            return
    pytest.fail(f'the independent check rejects the escape path: {why}')


def scene_for(obj, angles=(50.0, 40.0, 40.0, 40.0)):
    if obj.is_sphere:
        return paper_hand_scene(angles, radius=obj.radius)
    return paper_hand_scene(angles, half=np.asarray(obj.dimensions) / 2)


# ------------------------------------------------------------------ the paper's cases

def test_oracle_hand_matches_the_engine(paper):
    scene = paper_hand_scene()
    engine = np.array([np.sort(p.vertices, axis=0).ravel() for p in paper.pieces if p.is_segment])
    mine = np.array([np.sort(np.stack([a, b]), axis=0).ravel() for a,
                     b in zip(scene.seg_a, scene.seg_b)])
    assert len(engine) == len(mine) == 32
    assert np.allclose(np.sort(engine, axis=0), np.sort(mine, axis=0), atol=1e-12)
    palm = [p for p in paper.pieces if not p.is_segment]
    assert len(palm) == 1
    assert np.allclose(np.sort(palm[0].vertices, axis=0), np.sort(scene.prisms[0][0], axis=0),
                       atol=1e-9)
    assert GAP == pytest.approx(0.0166188, abs=1e-6)


def test_paper_15mm_cube_is_certified_escapes_by_default(paper):
    cube = objects.box([0.015] * 3)
    t = time.perf_counter()
    r = certified(paper, cube)
    TIMINGS['15 mm cube'] = time.perf_counter() - t
    assert r.verdict == Verdict.ESCAPES and r.certified, r.detail
    assert r.detail.startswith('certified:')
    assert verify_path(paper, cube, r.escape_path, start=(START, ID))[0]
    assert_path_checked(r, scene_for(cube))
    d = r.to_dict()
    assert len(d['escape_path']) == len(r.escape_path)


def test_paper_20mm_cube_is_certified_caged_by_default(paper):
    t = time.perf_counter()
    r = certified(paper, objects.box([0.020] * 3))
    TIMINGS['20 mm cube'] = time.perf_counter() - t
    assert r.verdict == Verdict.CAGED and r.certified, r.detail
    assert r.caged_volume > 0 and r.escape_path == []


def test_the_paper_cases_are_fast():
    # a few seconds on this machine; generous bound for slower ones
    assert TIMINGS, 'run with the two tests above'
    for name, seconds in TIMINGS.items():
        assert seconds < 20, f'{name}: {seconds:.1f} s'


# ------------------------------------------------------------------ cube sweep

SWEEP = [0.010, 0.013, 0.015, 0.0155, 0.016, 0.0165, 0.0167, 0.017, 0.0175, 0.018, 0.020, 0.022]


@pytest.mark.parametrize('edge', SWEEP)
def test_cube_sweep_never_contradicts_the_gap(paper, edge):
    cube = objects.box([edge] * 3)
    r = certified(paper, cube, time_budget=12.0)
    print(f'cube {edge * 1000:g} mm: {r.verdict.name} in {r.compute_time:.1f} s')
    if edge <= 0.0155:
        assert not (r.verdict == Verdict.CAGED and r.certified), r.detail
    if edge >= 0.0175:
        assert not (r.verdict == Verdict.ESCAPES and r.certified), r.detail
    # sharper, from the geometry: a cube narrower than the gap slips through face-on, a
    # wider one cannot pass between two second links (its every width is >= its edge)
    if edge < GAP:
        assert r.verdict != Verdict.CAGED
    else:
        assert r.verdict != Verdict.ESCAPES
    assert r.certified == (r.verdict != Verdict.UNCERTAIN)
    if r.verdict == Verdict.ESCAPES:
        assert_path_checked(r, scene_for(cube))
    if edge in (0.013, 0.015, 0.020, 0.022):
        assert r.verdict != Verdict.UNCERTAIN, r.detail


# ------------------------------------------------------------------ spheres

#: the largest sphere through the widest gap: half the distance between two second links
#: (the other openings are narrower: the fingertips end 2.2 mm from the axis, and the
#: first and third links lean inwards from the second ones)
SPHERE_PASS = GAP / 2


@pytest.mark.parametrize('offset, expected', [
    (-0.003, Verdict.ESCAPES), (-0.0005, Verdict.ESCAPES), (+0.0005, Verdict.CAGED),
    (+0.002, Verdict.CAGED), (-0.0001, None), (+0.0001, None)])
def test_spheres_on_both_sides_of_the_passing_size(paper, offset, expected):
    ball = objects.sphere([SPHERE_PASS + offset])
    r = certified(paper, ball, time_budget=12.0)
    print(f'sphere r = {ball.radius * 1000:.4f} mm: {r.verdict.name} in {r.compute_time:.1f} s')
    if expected is not None:
        assert r.verdict == expected and r.certified, r.detail
    elif offset < 0:
        assert r.verdict != Verdict.CAGED
    else:
        assert r.verdict != Verdict.ESCAPES
    if r.verdict == Verdict.ESCAPES:
        assert_path_checked(r, scene_for(ball))


# ------------------------------------------------------------------ random scenes

def _nominal(hand, obj, position, grid):
    return check_cage(hand, obj, position, ID, grid=grid, mode='nominal')


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(st.floats(35.0, 60.0), min_size=4, max_size=4),
       st.lists(st.floats(-6.0, 6.0), min_size=32, max_size=32),
       st.sampled_from(['box', 'sphere']),
       st.lists(st.floats(0.008, 0.022), min_size=3, max_size=3),
       st.floats(0.012, 0.020), st.sampled_from([72, 576]))
def test_random_postures_certified_verdicts_hold_up(angles, jitter, kind, dims, z, n_orient):
    """
    Random postures and objects.

    A certified ESCAPES path passes the independent dense checker (the truth for an escape); a
    certified CAGED is not contradicted by a finer nominal check (no escape found at 1 mm / 576
    orientations).

    A certified ESCAPES is *not* required to agree with the nominal verdict: nominal mode is
    the paper's cell-centre test, not a proof, and a checked escape through a passage
    narrower than its cells (a voxel, a 28° orientation cell at 576) may be closed there.
    Such a pair (certified ESCAPES with a path the oracle accepts, fine nominal CAGED) was
    seen on a loaded machine, where the time-limited proof steps take other routes.
    """
    hand = Hand.paper()
    per_finger = np.asarray(angles)[None, :] + np.asarray(jitter).reshape(8, 4)
    joints = {
        f'finger{f}_joint{j + 1}': math.radians(per_finger[f, j])
        for f in range(8)
        for j in range(4)
    }
    geometry = hand.geometry(joints)
    obj = objects.box(dims) if kind == 'box' else objects.sphere([dims[0] / 2])
    position = np.array([0.0, 0.0, z])
    coarse = GridSpec(voxel_size=0.002, orientations=n_orient)
    r = certified(geometry, obj, position, grid=coarse, time_budget=6.0)
    if r.verdict == Verdict.IN_COLLISION:
        return
    fine = _nominal(geometry, obj, position, GridSpec(voxel_size=0.001, orientations=576))
    print(f'{kind} {np.round(dims, 4)} z={z:.3f}: certified {r.verdict.name}, fine nominal '
          f'{fine.verdict.name}')
    if r.verdict == Verdict.ESCAPES:
        assert r.certified
        assert_path_checked(r, scene_for(obj, per_finger), start=(position, ID))
    elif r.verdict == Verdict.CAGED:
        assert r.certified
        assert fine.verdict != Verdict.ESCAPES, (r.detail, fine.detail)


# ------------------------------------------------------------------ the CAGED tests' cells

def test_ball_test_blocks_only_fully_covered_voxels(paper):
    """
    Every point of a voxel the ball test blocks is within the radius of the hand.

    (checked with the oracle's own distances at the corners, the centre and random points).
    """
    from cage_ros.engine.certify import ball_blocked, ball_grid
    from escape_oracle import _dist_to_segments, point_polytope_distance

    scene = paper_hand_scene()
    octagon = np.array([[0.014 * math.cos(f * math.pi / 4), 0.014 * math.sin(f * math.pi / 4)]
                        for f in range(8)])

    def palm_distance(p):
        """Distance to the octagonal plate (octagon × [−1, 1] mm), in closed form."""
        xy = p[:2]
        edges = np.stack([octagon, np.roll(octagon, -1, axis=0)], axis=1)
        e = edges[:, 1] - edges[:, 0]
        inside = np.all(
            e[:, 0] * (xy[1] - edges[:, 0, 1]) - e[:, 1] * (xy[0] - edges[:, 0, 0]) >= 0
        )
        if inside:
            dxy = 0.0
        else:
            t = np.clip(np.einsum('ij,ij->i', xy - edges[:, 0], e) / np.einsum('ij,ij->i', e, e),
                        0, 1)
            dxy = float(np.min(np.linalg.norm(xy - (edges[:, 0] + t[:, None] * e), axis=1)))
        dz = max(abs(float(p[2])) - 0.001, 0.0)
        return math.hypot(dxy, dz)

    radius = 0.0085
    grid = ball_grid(paper, START, 0.001)
    blocked = ball_blocked(paper, radius, grid)
    idx = np.argwhere(blocked)
    rng = np.random.default_rng(11)
    # the blocked voxels nearest the free space are the ones that matter: sample those
    from scipy.ndimage import binary_dilation

    rim = np.argwhere(blocked & binary_dilation(~blocked))
    sample = np.concatenate([rim[rng.choice(len(rim), 150, replace=False)],
                             idx[rng.choice(len(idx), 50, replace=False)]])
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    palm = scene.prisms[0][0]
    for v in sample:
        lo = np.asarray(grid.origin) + v * grid.voxel_size
        pts = np.concatenate([lo + corners * grid.voxel_size,
                              lo + rng.random((4, 3)) * grid.voxel_size,
                              [lo + 0.5 * grid.voxel_size]])
        for p in pts:
            d = float(_dist_to_segments(p, scene.seg_a, scene.seg_b).min())
            if d > radius:
                d = min(d, palm_distance(p))
            assert d <= radius + 1e-9, (v, p, d)
    assert abs(palm_distance(np.array([0.0, 0.0, 0.005])) - 0.004) < 1e-12
    assert abs(palm_distance(np.array([0.02, 0.0, 0.0])) - 0.006) < 1e-12
    assert abs(point_polytope_distance(np.array([0.0, 0.0, 0.005]), palm) - 0.004) < 1e-6


def test_shrunken_polytope_stays_inside_under_the_cell_motions():
    """Points of K, rotated by up to θ and moved by up to ε, stay inside the box."""
    from cage_ros.engine.certify import shrunken_polytope
    from scipy.spatial.transform import Rotation

    box = objects.box([0.02, 0.016, 0.012])
    half = np.array([0.01, 0.008, 0.006])
    theta, eps = math.radians(15), 0.0008
    k = shrunken_polytope(box.parts[0], theta, eps, box.symmetry)
    assert k is not None
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rots = Rotation.from_rotvec(axes * theta * rng.random((300, 1)) ** 0.3).as_matrix()
    shifts = rng.normal(size=(300, 3))
    shifts *= eps / np.linalg.norm(shifts, axis=1, keepdims=True)
    for r, e in zip(rots, shifts):
        moved = k.vertices @ r.T + e
        assert np.all(np.abs(moved) <= half + 1e-12)
    assert shrunken_polytope(box.parts[0], math.radians(95), eps, box.symmetry) is None


def test_polytope_proof_stops_at_its_deadline(paper):
    """
    The shrunken-polytope pass stops between batches once the deadline has passed.

    The shrunken-polytope pass over a whole orientation grid stops between batches once
    the deadline has passed (it used to run to the end, past the query's budget under
    load), and then proves nothing.
    """
    from cage_ros.engine import orientations
    from cage_ros.engine.certify import polytope_proof
    from cage_ros.engine.nominal import clear_cache
    from cage_ros.engine.query import make_voxel_grid

    clear_cache()
    obj = objects.box([0.02, 0.02, 0.02])
    red = orientations.reduce(orientations.grid(576), obj.symmetry)
    vgrid = make_voxel_grid(paper, obj,
                            GridSpec(voxel_size=0.002, box_size=None, orientations=576))
    start = vgrid.index_of(START)
    ok, _, _, note, guide = polytope_proof(paper, obj, vgrid, red, start, ID,
                                           deadline=time.perf_counter() - 1.0)
    assert not ok and guide is None
    assert note.startswith('time budget spent (0 of ')
    ok, _, _, note, _ = polytope_proof(paper, obj, vgrid, red, start, ID, deadline=None)
    assert 'time budget' not in note  # without a deadline it runs to its verdict
