"""
The general-shape benchmark family and its OMPL peer, as tests of the engine's soundness.

The general-shape benchmark family (bench/general_family.py) and its OMPL peer
(bench/ompl_peer.py), as tests of the engine's soundness.

* the generator: seeded determinism, ≥ 40 scenes, no colliding start (by the engine's exact
  test and by the independent hand of escape_oracle.py), labels that follow from geometry;
* the peer's compiled collision check agrees with the engine's exact test on random poses
  (it is the peer's yardstick: a wrong check would make the peer look better or worse);
* every certified ESCAPES path the engine returns on a subset of the family is re-checked
  densely by escape_oracle.check_path (its own hand, built from the paper's description,
  Liang–Barsky and separating-axis tests on an inflated box, dense sampling) — not by
  ``verify_path``;
* a peer path found by OMPL passes both ``verify_path`` and the oracle;
* opt-in (``CAGE_ROS_SLOW_TESTS=1``): every scene the engine certifies CAGED is attacked by
  the peer (RRT and KPIECE1, two seeds, ≥ 10 s each): a verified escape is a false
  certificate and fails the test; a known label contradicted by a certified verdict fails
  it too.
"""

import os
from pathlib import Path
import sys

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'bench'))

from cage_ros.engine.cobstacle import point_in_collision  # noqa: E402, I100
from cage_ros.engine.escape import verify_path  # noqa: E402
from cage_ros.engine.query import check_cage  # noqa: E402
from cage_ros.engine.result import GridSpec  # noqa: E402
from cage_ros.engine.rotations import quat_to_matrix  # noqa: E402
from escape_oracle import check_path, paper_hand_scene  # noqa: E402
import general_family as gf  # noqa: E402

slow = pytest.mark.skipif(not os.environ.get('CAGE_ROS_SLOW_TESTS'),
                          reason='set CAGE_ROS_SLOW_TESTS=1 for the OMPL attack on certified '
                                 'CAGED scenes')

#: box scenes of the family whose certified ESCAPES paths are re-checked in `make test`
#: (the engine's budget per scene is ESCAPE_BUDGET; a scene that ends UNCERTAIN is skipped,
#: but at least MIN_PATHS of them must give a path)
ESCAPE_SUBSET = ('brick-7', 'plate-10', 'rod-2', 'cube-1')
ESCAPE_BUDGET = 6.0
MIN_PATHS = 2


@pytest.fixture(scope='module')
def family():
    return gf.family()


def oracle_scene(scene):
    """Return the independent oracle's scene: its own paper hand at this scene's joint angles."""
    angles = np.degrees(gf.finger_angles(scene.joints))
    return paper_hand_scene(angles_deg=angles, half=np.asarray(scene.shape[1], float) / 2)


def oracle_ok(scene, path):
    why = ''
    for spacing in (2e-5, 2e-6):
        ok, why = check_path(oracle_scene(scene), path, start=(scene.position, scene.orientation),
                             spacing=spacing)
        if ok:
            return True, ''
    return False, why


# ------------------------------------------------------------------------ the generator

def test_family_is_seeded_large_and_collision_free(family):
    again = gf.family()
    assert again == family  # a pure function of the seed
    assert gf.family(seed=gf.SEED + 1) != family
    assert len(family) >= 40
    assert len({s.id for s in family}) == len(family)
    for s in family:
        assert s.expected in gf.LABELS
        x, r = np.asarray(s.position), quat_to_matrix(np.asarray(s.orientation))
        assert abs(np.linalg.norm(s.orientation) - 1) < 1e-12
        assert not point_in_collision(s.hand_geometry(), s.object(), x, r), s.id
        if s.shape[0] == 'box':  # and by the oracle's own hand and box test
            assert not oracle_scene(s).collides(x, r, 0.0), s.id
    kinds = {s.kind for s in family}
    assert {'plate', 'rod', 'brick', 'cylinder', 'bracket', 'ring', 'cube', 'brick-oc'} <= kinds


def test_family_hands_are_the_perturbations_of_the_issue(family):
    paper = np.array(gf.PAPER_ANGLES)
    for s in family:
        a = gf.finger_angles(s.joints)
        ratio = a / paper
        scaled = np.allclose(ratio, ratio[0, 0])
        delta = np.degrees(a - paper)
        changed = np.any(np.abs(delta) > 1e-9, axis=1)
        if scaled:
            assert 0.7 - 1e-9 <= ratio[0, 0] <= 1.15 + 1e-9, s.id
        else:
            assert 1 <= changed.sum() <= 3 and np.all(np.abs(delta) <= 15 + 1e-9), s.id


def test_cube_labels_follow_from_the_critical_gap(family):
    assert gf.CRITICAL_GAP == pytest.approx(0.016619, abs=1e-6)
    cubes = [s for s in family if s.kind == 'cube']
    assert [s.shape[1][0] for s in cubes] == list(gf.CUBES)
    assert min(gf.CUBES) == 0.016 and max(gf.CUBES) == 0.0172
    for s in cubes:
        a = s.shape[1][0]
        assert s.expected == ('escapes' if a < gf.CRITICAL_GAP else 'caged')
        assert s.near_threshold == (abs(a - gf.CRITICAL_GAP) <= gf.NEAR_THRESHOLD)
    assert sum(s.near_threshold for s in cubes) >= 2


def test_orientation_caged_bricks_have_an_escaping_inscribed_ball(family):
    oc = [s for s in family if s.orientation_caged]
    assert len(oc) >= 2
    for s in oc:
        a, b, c = sorted(s.shape[1])
        angles = gf.finger_angles(s.joints)
        assert a < gf.widest_gap(angles)  # the inscribed ball is not stopped by the widest gap
        z_lo, z_hi = gf.slab_window(angles[0], angles[1], a)
        assert z_hi - z_lo < b <= c  # the slab window is lower than the brick's other edges


def test_mesh_decomposition_is_the_mesh_solid():
    from cage_ros.engine.objects import point_in_mesh
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(3)
    for shape in [s.shape for s in gf.family() if s.shape[0] == 'mesh'][:4]:
        tris = gf.mesh_triangles(shape[1], shape[2])
        pts = rng.uniform(-0.012, 0.012, size=(4000, 3))
        in_mesh = point_in_mesh(pts, tris)
        in_pieces = np.zeros(len(pts), bool)
        for v in gf.solid_pieces(shape):
            in_pieces |= Delaunay(v).find_simplex(pts) >= 0
        assert in_mesh.sum() > 50
        assert np.array_equal(in_mesh, in_pieces)


# ------------------------------------------------------------------------ the peer's check

def test_peer_collision_check_agrees_with_the_exact_test(family):
    """
    Poses around each start (shifted by a few mm, turned up to 0.6 rad).

    And poses within 1e-6 m of contact on both sides (bisection between a free and a colliding
    one).
    """
    ompl_peer = pytest.importorskip('ompl_peer')
    from cage_ros.engine.escape import exp_rotation
    from cage_ros.engine.rotations import quat_multiply

    rng = np.random.default_rng(7)
    by_id = gf.by_id(family)

    def agree(sat, hand, obj, x, q):
        r = quat_to_matrix(q)
        c = sat.clearance(x, r)
        exact = point_in_collision(hand, obj, x, r)
        if abs(c) > 1e-12:  # (exact contact is a measure-zero event)
            assert (c <= 0) == exact, (x.tolist(), q.tolist(), c)
        return not exact

    # (not the ring: the engine's exact test takes ~1 s per free pose of its 128 triangles)
    for sid in ('plate-1', 'rod-5', 'brick-3', 'cylinder-1', 'bracket-1', 'cube-4'):
        s = by_id[sid]
        hand, obj = s.hand_geometry(), s.object()
        sat = ompl_peer.SolidSAT(hand, gf.solid_pieces(s.shape))
        q0 = np.asarray(s.orientation)
        mesh = s.shape[0] == 'mesh'  # the engine's exact test is slow on meshes (ray parity)
        poses = []
        for k in range(200):
            spread = 0.002 + 0.00005 * k  # widening until both kinds are seen
            x = np.asarray(s.position) + rng.uniform(-spread, spread, size=3)
            v = rng.normal(size=3)
            q = quat_multiply(q0, exp_rotation(v / np.linalg.norm(v) * rng.uniform(0, 0.6)))
            poses.append((x, q, agree(sat, hand, obj, x, q)))
            if k >= (10 if mesh else 30) and min(sum(p[2] for p in poses),
                                                 sum(not p[2] for p in poses)) >= 3:
                break
        free = [p for p in poses if p[2]]
        hit = [p for p in poses if not p[2]]
        assert free and hit, sid  # the sample has both kinds of poses
        pairs = 1 if mesh else 3
        for (xa, qa, _), (xb, _, _) in zip(free[:pairs], hit[:pairs]):
            lo, hi = 0.0, 1.0  # along the translation from a free pose towards a colliding spot
            for _ in range(12 if mesh else 22):
                mid = (lo + hi) / 2
                if agree(sat, hand, obj, xa + mid * (xb - xa), qa):
                    lo = mid
                else:
                    hi = mid


# ------------------------------------------------------------------------ dense re-check

def test_certified_escape_paths_pass_the_independent_dense_check(family):
    by_id = gf.by_id(family)
    checked = []
    for sid in ESCAPE_SUBSET:
        s = by_id[sid]
        r = check_cage(s.hand_geometry(), s.object(), s.position, s.orientation,
                       grid=GridSpec(voxel_size=0.001, orientations=4608), mode='certified',
                       time_budget=ESCAPE_BUDGET)
        assert r.verdict.name != 'CAGED' or s.expected != 'escapes', sid
        if r.verdict.name != 'ESCAPES':
            continue
        assert r.certified and s.expected != 'caged', sid
        ok, why = oracle_ok(s, r.escape_path)
        assert ok, f"{sid}: the engine's certified path fails the dense check: {why}"
        checked.append(sid)
    assert len(checked) >= MIN_PATHS, (
        f'only {checked} gave an ESCAPES path within {ESCAPE_BUDGET} s'
    )
    print(f'\ncertified ESCAPES paths that passed the dense check: {checked}')


def test_a_peer_path_passes_verify_path_and_the_dense_check(family):
    ompl_peer = pytest.importorskip('ompl_peer')
    pytest.importorskip('ompl')
    s = gf.by_id(family)['brick-7']
    runs = ompl_peer.peer_runs([s.id], ['RRT'], [1], budget=20.0, keep_paths=True)
    assert runs[0].verified, runs[0].why
    path = [(np.array(x), np.array(q)) for x, q in runs[0].path]
    assert verify_path(s.hand_geometry(), s.object(), path,
                       start=(np.array(s.position), np.array(s.orientation)))[0]
    ok, why = oracle_ok(s, path)
    assert ok, why


# ------------------------------------------------------------------------ slow: the attack

@slow
def test_certified_caged_scenes_survive_the_peer_attack(family):
    ompl_peer = pytest.importorskip('ompl_peer')
    pytest.importorskip('ompl')
    caged = []
    for s in family:
        r = check_cage(s.hand_geometry(), s.object(), s.position, s.orientation,
                       grid=GridSpec(voxel_size=0.001, orientations=4608), mode='certified')
        if r.verdict.name == 'CAGED':
            assert s.expected != 'escapes', (
                f'{s.id}: certified CAGED but known to escape ({s.basis})'
            )
            caged.append(s.id)
        if r.verdict.name == 'ESCAPES':
            assert s.expected != 'caged', f'{s.id}: certified ESCAPES but known caged ({s.basis})'
    budget = float(os.environ.get('CAGE_ROS_PEER_ATTACK_S', '10'))
    assert budget >= 10.0
    runs = ompl_peer.peer_runs(caged, ['RRT', 'KPIECE1'], [1, 2], budget=budget, keep_paths=True)
    false = [(r.scene, r.planner, r.seed) for r in runs if r.verified]
    assert not false, f'false CAGED certificates: the peer found verified escapes for {false}'
    print(f'\n{len(caged)} certified CAGED scenes survived {len(runs)} peer runs of {budget:g} s: '
          f'{caged}')
