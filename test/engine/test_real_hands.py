"""
Real hand descriptions from the example-robot-data wheel (a test dependency in requirements.in).

Allegro (URDF, primitives) and the Psyonic Ability hand of alex_description (OBJ collision meshes
through package://example-robot-data/..., <mimic> joints), found through the ament index of the
wheel's prefix, as ROS would find them.
"""

import importlib.metadata
from pathlib import Path
import re

from cage_ros.engine import objects
from cage_ros.engine.query import check_cage
from cage_ros.engine.result import GridSpec, Verdict
from cage_ros.model.description import DescriptionError, load_hand, subtree
from cage_ros.model.hand import Hand, HandError
from cage_ros.model.packages import PackageResolver
import numpy as np
import pytest

#: coarse grid: the tests stay cheap
GRID = GridSpec(voxel_size=0.002, orientations=576, box_size=None)
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope='module')
def resolver():
    """Return the wheel's cmeel.prefix as the only ament prefix (it has an ament index)."""
    try:
        dist = importlib.metadata.distribution('example-robot-data')
    except importlib.metadata.PackageNotFoundError:
        pytest.fail('example-robot-data is not installed: it is a test dependency '
                    '(requirements.in); '
                    'run `make setup`')
    prefix = Path(dist.locate_file('cmeel.prefix'))
    return PackageResolver(ament_prefix_path=str(prefix), ros_package_path='')


@pytest.fixture(scope='module')
def robots(resolver):
    return resolver.find('example-robot-data') / 'robots'


def test_the_wheel_is_an_ament_prefix(resolver, robots):
    assert (robots / 'allegro_hand_description' / 'urdf' / 'allegro_right_hand.urdf').is_file()
    # the visual meshes' package:// URIs point at real files through the same lookup
    text = (robots / 'allegro_hand_description' / 'urdf' / 'allegro_right_hand.urdf').read_text()
    uris = set(re.findall(r'package://example-robot-data/([^"]+)', text))
    assert len(uris) >= 10
    assert all((resolver.find('example-robot-data') / u).is_file() for u in uris)


# ----------------------------------------------------------------------------- Allegro


@pytest.fixture(scope='module')
def allegro(resolver, robots):
    return load_hand(robots / 'allegro_hand_description' / 'urdf' / 'allegro_right_hand.urdf',
                     packages=resolver)


def test_allegro_loads(allegro):
    assert allegro.name == 'allegro_hand_right' and allegro.base_frame == 'palm_link'
    assert len(allegro.joint_names) == 16
    g = allegro.geometry()
    assert len(g.pieces) == 17 and len(g.spheres) == 4  # boxes and the fingertip spheres


def test_allegro_open_hand_escapes_certified(allegro):
    g = allegro.geometry(allegro.default_positions())  # flat hand (joint_12.0 at its lower limit)
    res = check_cage(g, objects.from_name('sphere', [0.01]), np.array([0.04, 0.0, 0.05]), IDENTITY,
                     grid=GRID, mode='certified')
    assert res.verdict == Verdict.ESCAPES and res.certified, res.detail


def test_allegro_colliding_pose(allegro):
    g = allegro.geometry(allegro.default_positions())
    palm_centre = g.pieces[0].vertices.mean(axis=0)
    assert g.piece_links[0] == 'palm_link'
    res = check_cage(g, objects.from_name('sphere', [0.01]), palm_centre, IDENTITY, grid=GRID,
                     mode='certified')
    assert res.verdict == Verdict.IN_COLLISION


# ----------------------------------------------------------------------------- Psyonic


@pytest.fixture(scope='module')
def psyonic_text(robots):
    whole = (robots / 'alex_description' / 'urdf' / 'alex_psyonic_hands.urdf').read_text()
    text = subtree(whole, 'RightPsyonicAbilityBaseLink', name='psyonic_right')
    with pytest.raises(DescriptionError, match="'NoSuchLink' is not in the description"):
        subtree(whole, 'NoSuchLink')
    return text


def test_psyonic_vendor_mimic_names_are_refused_clearly(psyonic_text, resolver):
    """
    A <mimic> naming a joint that does not exist is refused, naming both.

    alex_psyonic_hands.urdf's <mimic joint="index_q1"> names a joint that does not exist
    (the joint is Right_index_q1): refused, naming both.
    """
    with pytest.raises(HandError, match=r"joint 'Right_index_q2' mimics unknown joint 'index_q1'"):
        Hand.from_urdf(psyonic_text, package_dirs=resolver)


@pytest.fixture(scope='module')
def psyonic(psyonic_text, resolver):
    fixed = re.sub(r'<mimic joint\s*=\s*"(\w+)_q1"', r'<mimic joint="Right_\1_q1"', psyonic_text)
    return load_hand(fixed, packages=resolver)  # URDF text, as on robot_description


def test_psyonic_loads_meshes_and_mimic(psyonic):
    assert psyonic.joint_names == ('Right_index_q1', 'Right_middle_q1', 'Right_ring_q1',
                                   'Right_pinky_q1',
                                   'Right_thumb_q1',
                                   'Right_thumb_q2')  # the q2 finger joints are mimic
    g = psyonic.geometry()
    assert len(g.pieces) > 10_000  # OBJ meshes, one piece per triangle
    assert {'RightPsyonicAbilityBaseLink', 'Right_index_L2',
            'Right_thumb_L2'} <= set(g.piece_links)
    # Right_index_q2 = 1.05851325 * Right_index_q1 + 0.72349796 (about z)
    for q1 in (0.0, 0.8):
        poses = psyonic.link_poses({'Right_index_q1': q1})
        rel = np.linalg.inv(poses['Right_index_L1']) @ poses['Right_index_L2']
        rz = np.arctan2(rel[1, 0], rel[0, 0])
        assert rz == pytest.approx(1.05851325 * q1 + 0.72349796 + 0.084474,
                                   abs=1e-9)  # + origin yaw
    with pytest.raises(HandError, match='mimic joint'):
        psyonic.geometry({'Right_index_q2': 0.1})


def test_psyonic_open_hand_escapes_certified(psyonic):
    g = psyonic.geometry()  # defaults: fingers straight
    res = check_cage(g, objects.from_name('sphere', [0.005]), np.array([-0.1, 0.0, 0.17]),
                     IDENTITY,
                     grid=GRID, mode='certified')
    assert res.verdict == Verdict.ESCAPES and res.certified, res.detail


def test_psyonic_colliding_pose(psyonic):
    g = psyonic.geometry()
    on_palm = g.pieces[0].vertices.mean(axis=0)  # the centroid of a palm mesh triangle
    res = check_cage(g, objects.from_name('sphere', [0.005]), on_palm, IDENTITY, grid=GRID,
                     mode='certified')
    assert res.verdict == Verdict.IN_COLLISION


# ----------------------------------------------------------------------------- memory

_MEMORY_CHILD = r"""
import json, sys
import numpy as np
from cage_ros.engine import objects
from cage_ros.engine.query import check_cage, plan_query
from cage_ros.engine.result import GridSpec
from cage_ros.model.description import load_hand
from cage_ros.model.packages import PackageResolver

def status(key):  # VmRSS now, VmHWM its peak (ru_maxrss would carry the parent's over exec)
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key))

if __name__ == "__main__":
    prefix, urdf, name, voxel, mode, n_orientations = sys.argv[1:7]
    hand = load_hand(urdf, packages=PackageResolver(ament_prefix_path=prefix, ros_package_path=""))
    g = hand.geometry(hand.default_positions())
    obj = objects.from_name(name, [0.01] if name == "sphere" else [0.02, 0.02, 0.02])
    x, grid = np.array([0.04, 0.0, 0.05]), GridSpec(voxel_size=float(voxel), orientations=int(n_orientations),
                                                  box_size=None)
    budget = plan_query(g, obj, x, grid).memory  # the tightest budget the query is admitted with
    before = status("VmRSS")
    res = check_cage(g, obj, x, np.array([0, 0, 0, 1.0]), grid=grid, mode=mode, memory_budget=budget)
    peak = status("VmHWM")
    print(json.dumps({"budget": budget, "before": before, "peak": peak, "verdict": res.verdict.name}))
"""  # noqa: E501 - the child's code, as it runs


@pytest.mark.parametrize('name, voxel, mode, n_orientations', [
    ('sphere', 0.001, 'nominal', 576), ('sphere', 0.001, 'certified', 576),
    ('box', 0.001, 'nominal', 72),  # the fingertip spheres against a box: 0.8 GiB before
])
def test_allegro_queries_stay_within_the_memory_budget(resolver, robots, tmp_path, name, voxel,
                                                       mode,
                                                       n_orientations):
    """
    Issue 14.

    A sphere in nominal mode at 1 mm used 9.2 GiB against an estimate of 179.5 MiB (a distance over
    every voxel of a piece's box at once). Each query runs in a child process (one worker: the
    evaluation runs in it) with ``memory_budget`` set to the query's own estimate; what the query
    adds to the resident memory stays within 20 % of it.  bench/real_hands.py prints the figures of
    every mode.
    """
    import json
    import os
    import subprocess
    import sys

    script = tmp_path / 'child.py'
    script.write_text(_MEMORY_CHILD)
    urdf = robots / 'allegro_hand_description' / 'urdf' / 'allegro_right_hand.urdf'
    prefix = str(resolver.find('example-robot-data').parent.parent)
    env = dict(os.environ, CAGE_ROS_WORKERS='1')
    out = subprocess.run([sys.executable, str(script), prefix, str(urdf), name, str(voxel), mode,
                          str(n_orientations)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    m = json.loads(out.stdout.strip().splitlines()[-1])
    assert m['peak'] - m['before'] <= 1.2 * m['budget'], m


# ----------------------------------------------------------------------------- large meshes


@pytest.fixture(scope='module')
def ring_hand(tmp_path_factory):
    """
    Return a hand whose one link is a closed.

    Non-convex mesh of 24 000 triangles (a torus: major radius 40 mm, tube radius 12 mm), more than
    the 20 000 a mesh file could have before.
    """
    import trimesh

    d = tmp_path_factory.mktemp('ring')
    ring = trimesh.creation.torus(major_radius=0.04, minor_radius=0.012, major_sections=200,
                                  minor_sections=60)
    assert len(ring.faces) == 24_000 and ring.is_watertight and not ring.is_convex
    ring.export(d / 'ring.stl')
    (d / 'ring.urdf').write_text(
        '<robot name="ring"><link name="base"><collision><geometry>'
        '<mesh filename="ring.stl"/></geometry></collision></link></robot>'
    )
    return Hand.from_urdf(d / 'ring.urdf')


def test_a_24000_triangle_mesh_loads_exactly(ring_hand):
    g = ring_hand.geometry()
    assert len(g.pieces) == 24_000  # its triangles, not a convex hull
    assert all(len(p.vertices) == 3 for p in g.pieces)


def test_a_24000_triangle_hand_gives_certified_answers(ring_hand):
    g = ring_hand.geometry()
    # through the hole along the axis: out
    res = check_cage(g, objects.from_name('sphere', [0.005]), np.zeros(3), IDENTITY, grid=GRID,
                     mode='certified')
    assert res.verdict == Verdict.ESCAPES and res.certified, res.detail
    # inside the tube (the triangles are the tube's wall): enclosed
    res = check_cage(g, objects.from_name('sphere', [0.004]), np.array([0.04, 0.0, 0.0]), IDENTITY,
                     grid=GRID,
                     mode='certified')
    assert res.verdict == Verdict.CAGED and res.certified, res.detail
    # an independent look at the certificate: the tube's wall is the torus surface, so every
    # point at distance >= 4 mm from it on the tube's side is at most 12 - 4 = 8 mm from the
    # tube's centre circle; the confined voxels must all be such points
    centres = np.asarray(res.caged_voxels)
    assert len(centres) > 100
    rho = np.hypot(centres[:, 0], centres[:, 1])
    tube = np.hypot(rho - 0.04, centres[:, 2])
    assert np.all(tube <= 0.012 + GRID.voxel_size * np.sqrt(3))


# ----------------------------------------------------------------------------- closed Allegro


def _closed_allegro_joints():
    """Fingers flexed 1.3 rad at each joint, the thumb opposed (as bench/real_hands.py)."""
    flex, thumb = (0.0, 1.3, 1.3, 1.3), (1.396, 0.8, 0.6, 0.6)
    q = {f'joint_{4 * f + j}.0': flex[j] for f in range(3) for j in range(4)}
    q.update({f'joint_{12 + j}.0': thumb[j] for j in range(4)})
    return q


def _spheres_clear(g, obj, path, spacing):
    """
    Return the hand's fingertip spheres along a path.

    Sampled densely with the oracle's inflation (escape_oracle ignores hand spheres): True when no
    sample comes within reach of one.
    """
    from scipy.spatial.transform import Rotation

    half = None if obj.is_sphere else np.asarray(obj.dimensions) / 2
    reach_r = obj.radius if obj.is_sphere else float(np.linalg.norm(half))
    for (xa, qa), (xb, qb) in zip(path[:-1], path[1:]):
        ra, rb = Rotation.from_quat(qa), Rotation.from_quat(qb)
        angle = (ra.inv() * rb).magnitude()
        reach = float(np.linalg.norm(np.asarray(xb) - np.asarray(xa))) + reach_r * angle
        n = max(1, int(np.ceil(reach / spacing)))
        inflate = reach / (2 * n) + 1e-12
        for t in np.linspace(0.0, 1.0, n + 1):
            x = np.asarray(xa) + t * (np.asarray(xb) - np.asarray(xa))
            rot = (ra * Rotation.from_rotvec(t * (ra.inv() * rb).as_rotvec())).as_matrix()
            for c, rs in zip(g.spheres[:, :3], g.spheres[:, 3]):
                if obj.is_sphere:
                    d = float(np.linalg.norm(c - x)) - obj.radius
                else:  # distance from the sphere's centre to the box, in the box's frame
                    local = rot.T @ (c - x)
                    d = float(np.linalg.norm(np.maximum(np.abs(local) - half, 0.0)))
                if d <= rs + inflate:
                    return False
    return True


@pytest.mark.parametrize('kind', ['sphere', 'cube'])
def test_closed_allegro_never_gives_a_false_certificate(allegro, kind):
    """
    Issue 14, item 7: a closed Allegro posture around a sphere or a cube.

    Whatever the verdict, it is checked by code that shares nothing with the engine: an ESCAPES
    path by the dense inflated oracle (test/escape_oracle.py, the hand's boxes as prisms) and a
    dense test of the fingertip spheres; a CAGED verdict against straight escapes in 26 + 64
    directions checked the same way (one passing would refute it).
    """
    from escape_oracle import check_path, Scene

    g = allegro.geometry(_closed_allegro_joints())
    x0 = np.array([0.034, -0.021, -0.039])  # in front of the palm, under the curled fingers
    obj = objects.from_name('sphere',
                            [0.012]) if kind == 'sphere' else objects.from_name('box', [0.016] * 3)
    res = check_cage(g, obj, x0, IDENTITY, grid=GRID, mode='certified')
    assert res.verdict in (Verdict.CAGED, Verdict.ESCAPES, Verdict.UNCERTAIN), res.detail
    # a point segment inside the palm box (the oracle needs one)
    palm = g.pieces[0].vertices.mean(axis=0)
    scene = Scene([(palm, palm + 1e-6)], [p.vertices for p in g.pieces],
                  radius=obj.radius if obj.is_sphere else None,
                  half=None if obj.is_sphere else np.asarray(obj.dimensions) / 2)
    if res.verdict == Verdict.ESCAPES:
        assert res.certified
        path = [(np.asarray(p), np.asarray(q)) for p, q in res.escape_path]
        ok, why = False, ''
        for spacing in (1e-4, 2e-5):
            ok, why = check_path(scene, path, start=(x0, IDENTITY), spacing=spacing)
            if ok and _spheres_clear(g, obj, path, spacing):
                break
            ok = False
        assert ok, f'the independent check rejects the certified path: {why}'
    elif res.verdict == Verdict.CAGED:
        assert res.certified
        rng = np.random.default_rng(0)
        dirs = [np.array(d, float) for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)]
        dirs = [d - 1 for d in dirs] + list(rng.normal(size=(64, 3)))
        lo, hi = g.bounds()
        for d in dirs:
            d = d / np.linalg.norm(d)
            path = [(x0, IDENTITY), (x0 + d * (np.linalg.norm(hi - lo) + 0.05), IDENTITY)]
            ok, _ = check_path(scene, path, start=(x0, IDENTITY), spacing=1e-4)
            assert not (ok and _spheres_clear(g, obj, path,
                                              1e-4)), f'CAGED, but it leaves along {d}'
