"""
Cold start (issue 12, item 6).

Heavy modules stay unloaded unless needed, the prebuilt paper hand and the cached orientation hulls
are exactly what building them gives, and a stale or damaged cache file is ignored (recomputed),
never trusted.

The speed itself is measured by ``bench/cold_start.py``, not here (no timed tests).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

from cage_ros.engine import orientations as o
from cage_ros.engine import parallel
from cage_ros.model.hand import (
    Hand,
    load_prebuilt,
    PAPER_HAND_PREBUILT,
    PAPER_HAND_URDF,
    save_prebuilt,
)
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_20 = ROOT / 'cage_ros' / 'data' / 'examples' / 'paper_cube_20mm.yaml'
HEAVY = ('trimesh', 'yourdfpy', 'lxml', 'matplotlib', 'rclpy')


def _fresh_python(code: str, tmp_path: Path, **env) -> dict:
    """Run ``code`` in a new interpreter (in an empty folder); it prints one JSON line."""
    full_env = dict(os.environ, CAGE_ROS_WORKERS='1', CAGE_ROS_CACHE_DIR=str(tmp_path / 'cache'),
                    **env)
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=300,
                          cwd=tmp_path, env=full_env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- lazy imports

def test_importing_the_engine_and_cli_loads_no_heavy_module(tmp_path):
    out = _fresh_python(
        'import json, sys\n'
        'import cage_ros.engine.query, cage_ros.tools.cli, cage_ros.model.scene, '
        'cage_ros.model.hand\n'
        f"print(json.dumps([m for m in {HEAVY + ('scipy',)!r} if m in sys.modules]))", tmp_path)
    assert out == []


def test_box_scene_with_the_paper_hand_imports_no_mesh_or_urdf_library(tmp_path):
    out = _fresh_python(
        'import json, sys\n'
        'from cage_ros.tools.common import run_scene\n'
        f'scene, r = run_scene({str(EXAMPLE_20)!r})\n'
        f"print(json.dumps({{'verdict': r.verdict.name, 'loaded': [m for m in {HEAVY!r} if m in "
        f'sys.modules]}}))',
        tmp_path)
    assert out == {'verdict': 'CAGED', 'loaded': []}


def test_a_urdf_hand_still_goes_through_the_urdf_parser(tmp_path):
    """The control: the same hand given as a URDF file (not the built-in name) is parsed."""
    out = _fresh_python(
        'import json, sys\n'
        'from cage_ros.model.hand import Hand, PAPER_HAND_URDF\n'
        'h = Hand.load(str(PAPER_HAND_URDF))\n'
        "print(json.dumps(['yourdfpy' in sys.modules, len(h.joint_names)]))", tmp_path)
    assert out == [True, 32]


# ----------------------------------------------------------------------------- prebuilt hand

def _assert_same_hand(a: Hand, b: Hand) -> None:
    assert (a.name, a.base_frame, a.joint_names, a.link_names) == (b.name, b.base_frame,
                                                                   b.joint_names, b.link_names)
    assert a.limits() == b.limits() and a.default_positions() == b.default_positions()
    assert a.under_approximation == b.under_approximation and a.urdf_xml == b.urdf_xml
    assert repr(a) == repr(b)
    assert len(a._joints) == len(b._joints)  # noqa: SLF001 - the kinematic tree, field by field
    for ja, jb in zip(a._joints, b._joints):  # noqa: SLF001
        assert (ja.name, ja.type, ja.parent, ja.child, ja.mimic) == (jb.name, jb.type, jb.parent,
                                                                     jb.child, jb.mimic)
        assert np.array_equal(ja.origin, jb.origin) and np.array_equal(ja.axis, jb.axis)
    assert a._shapes.keys() == b._shapes.keys()  # noqa: SLF001
    for link in a._shapes:  # noqa: SLF001
        sa, sb = a._shapes[link], b._shapes[link]  # noqa: SLF001
        assert sa.spheres == sb.spheres and len(sa.pieces) == len(sb.pieces)
        for pa, pb in zip(sa.pieces, sb.pieces):
            assert np.array_equal(pa.vertices, pb.vertices)
            assert np.array_equal(pa.face_normals, pb.face_normals)
            assert np.array_equal(pa.edge_dirs, pb.edge_dirs)
    q = {n: 0.3 for n in a.joint_names[::3]}
    ga, gb = a.geometry(q), b.geometry(q)
    assert ga.piece_links == gb.piece_links
    assert all(np.array_equal(x.vertices, y.vertices) for x, y in zip(ga.pieces, gb.pieces))


def test_shipped_prebuilt_paper_hand_equals_the_urdf_build():
    """
    If this fails, the URDF, its mesh or the hand builder changed.

    Run scripts/make_paper_hand.py (Hand.paper() meanwhile parses the URDF, so it stays right).
    """
    prebuilt = load_prebuilt(PAPER_HAND_PREBUILT, PAPER_HAND_URDF)
    assert prebuilt is not None, (
        'the shipped paper_hand.npz is stale: run scripts/make_paper_hand.py'
    )
    _assert_same_hand(prebuilt, Hand.from_urdf(PAPER_HAND_URDF))
    _assert_same_hand(Hand.paper(), Hand.from_urdf(PAPER_HAND_URDF))


@pytest.fixture()
def hand_copy(tmp_path):
    folder = tmp_path / 'hands'
    folder.mkdir()
    for name in ('paper_hand.urdf', 'paper_palm.stl', 'paper_hand.npz'):
        shutil.copy(PAPER_HAND_URDF.parent / name, folder / name)
    return folder


def test_prebuilt_hand_is_ignored_when_a_source_changed(hand_copy):
    urdf, npz = hand_copy / 'paper_hand.urdf', hand_copy / 'paper_hand.npz'
    assert load_prebuilt(npz, urdf) is not None
    stl = hand_copy / 'paper_palm.stl'
    stl.write_bytes(stl.read_bytes() + b'\n')  # the mesh changed
    assert load_prebuilt(npz, urdf) is None
    shutil.copy(PAPER_HAND_URDF.parent / 'paper_palm.stl', stl)
    urdf.write_text(urdf.read_text().replace('lower="-', 'lower="-0', 1))  # the URDF changed
    assert load_prebuilt(npz, urdf) is None
    assert load_prebuilt(npz, hand_copy / 'other.urdf') is None  # built from another file


@pytest.mark.parametrize('damage', ['garbage', 'truncated', 'empty', 'missing'])
def test_damaged_prebuilt_hand_is_ignored(hand_copy, damage):
    urdf, npz = hand_copy / 'paper_hand.urdf', hand_copy / 'paper_hand.npz'
    data = npz.read_bytes()
    if damage == 'garbage':
        npz.write_bytes(bytes(range(256)) * 8)
    elif damage == 'truncated':
        npz.write_bytes(data[: len(data) // 2])
    elif damage == 'empty':
        npz.write_bytes(b'')
    else:
        npz.unlink()
    assert load_prebuilt(npz, urdf) is None


def test_prebuilt_roundtrip_of_a_hand_with_spheres_mimic_and_prisms(tmp_path):
    urdf = tmp_path / 'h.urdf'
    urdf.write_text("""<robot name="h"><link name="base"><collision><geometry><box size="0.01 0.02 0.03"/>
      </geometry></collision></link>
      <link name="a"><collision><origin xyz="0.01 0 0" rpy="0 0.2 0"/><geometry><cylinder radius="0.003"
        length="0.02"/></geometry></collision><collision><geometry><sphere radius="0.004"/></geometry>
        </collision></link><link name="b"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="j2" type="prismatic"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/>
        <limit lower="0" upper="0.01" effort="1" velocity="1"/><mimic joint="j1" multiplier="0.5"
        offset="0.001"/></joint></robot>""")  # noqa: E501 - the XML as written
    built = Hand.from_urdf(urdf)
    save_prebuilt(built, tmp_path / 'h.npz', [urdf])
    _assert_same_hand(load_prebuilt(tmp_path / 'h.npz', urdf), built)


# ----------------------------------------------------------------------------- orientation hulls

GROUPS = {'identity': None, 'cube': o.cube_group(), 'box': o.box_group((1, 2, 3)),
          'square_x': o.box_group((2, 1, 1)), 'square_y': o.box_group((1, 2, 1)),
          'square_z': o.box_group((1, 1, 2))}


def _hull_input(n: int, group):
    q = o.hopf_grid(n).quaternions
    if group is None:
        idx = np.arange(n)
        return f'hopf_{n}', q, np.concatenate([idx, idx])
    _, members, lab = o.finite_class_members(q, group)
    return o.reduced_cache_name(n, group), members, np.concatenate([lab, lab])


@pytest.mark.parametrize('n', [72, 576])
@pytest.mark.parametrize('group', list(GROUPS))
def test_shipped_hull_equals_the_computed_one(n, group):
    name, points, labels = _hull_input(n, GROUPS[group])
    path = o._DATA_DIR / f'{name}.npz'  # noqa: SLF001
    shipped = o._load_entry(path, points, labels)  # noqa: SLF001
    assert shipped is not None, f'{path.name} is missing or stale: run scripts/make_grids.py'
    fresh = o.sphere_hull_graph(np.concatenate([points, -points]), labels)
    assert np.array_equal(shipped.edges, fresh.edges)
    assert shipped.covering_angle == fresh.covering_angle


@pytest.mark.parametrize('group', list(GROUPS))
def test_shipped_4608_hulls_are_valid_for_the_current_grid(group):
    """
    The shipped 4608 hulls are checked by their points and labels.

    (Recomputing them takes ~2 s each: the points and labels are checked instead; the
    72/576 test above shows that the entries are what the hull computation gives.)
    """
    name, points, labels = _hull_input(4608, GROUPS[group])
    assert o._load_entry(o._DATA_DIR / f'{name}.npz', points, labels) is not None  # noqa: SLF001


def test_every_shipped_grid_file_is_one_the_code_asks_for():
    wanted = {_hull_input(n, g)[0] for n in (72, 576, 4608) for g in GROUPS.values()}
    wanted |= {'hopf_36864', o.reduced_cache_name(36864, o.cube_group())}
    shipped = {p.stem for p in o._DATA_DIR.glob('*.npz')}  # noqa: SLF001
    assert shipped == wanted


def _user_cache_case(tmp_path, monkeypatch):
    monkeypatch.setenv('CAGE_ROS_CACHE_DIR', str(tmp_path))
    q = o.random_quaternions(200, 7)
    labels = np.concatenate([np.arange(200), np.arange(200)])
    return q, labels


def test_user_cache_entry_equals_the_computed_hull_and_is_used(tmp_path, monkeypatch):
    q, labels = _user_cache_case(tmp_path, monkeypatch)
    computed = o._cached_sphere_hull('t_user', q, labels)  # noqa: SLF001
    (entry,) = tmp_path.glob('t_user-*.npz')
    assert not list(tmp_path.glob('*.tmp'))  # written atomically, nothing left behind

    def fail(*_a, **_k):
        raise AssertionError('recomputed although a valid cache entry exists')

    monkeypatch.setattr(o, 'sphere_hull_graph', fail)
    cached = o._cached_sphere_hull('t_user', q, labels)  # noqa: SLF001
    assert np.array_equal(cached.edges, computed.edges)
    assert cached.covering_angle == computed.covering_angle
    assert entry.is_file()


@pytest.mark.parametrize('damage',
                         ['garbage', 'truncated', 'empty', 'bad_edges', 'negative_cover'])
def test_corrupt_user_cache_entry_is_ignored_and_replaced(tmp_path, monkeypatch, damage):
    q, labels = _user_cache_case(tmp_path, monkeypatch)
    good = o._cached_sphere_hull('t_bad', q, labels)  # noqa: SLF001
    (entry,) = tmp_path.glob('t_bad-*.npz')
    data = entry.read_bytes()
    if damage == 'garbage':
        entry.write_bytes(b'PK\x03\x04' + bytes(range(256)) * 4)
    elif damage == 'truncated':
        entry.write_bytes(data[: len(data) // 2])
    elif damage == 'empty':
        entry.write_bytes(b'')
    elif damage == 'bad_edges':  # same points and labels, an edge to a label that does not exist
        o.save_hull_entry(entry, q, o.SphereHull(np.array([[0, 10**6]]), good.covering_angle),
                          labels)
    else:
        o.save_hull_entry(entry, q, o.SphereHull(good.edges, -1.0), labels)
    again = o._cached_sphere_hull('t_bad', q, labels)  # noqa: SLF001
    assert np.array_equal(again.edges, good.edges) and again.covering_angle == good.covering_angle
    # the damaged entry was rewritten with the recomputed hull
    assert o._load_entry(entry, q, labels) is not None  # noqa: SLF001


def test_unwritable_cache_is_not_an_error(tmp_path, monkeypatch):
    blocker = tmp_path / 'file'
    blocker.write_text('not a folder')
    monkeypatch.setenv('CAGE_ROS_CACHE_DIR', str(blocker / 'cache'))
    q = o.random_quaternions(100, 3)
    labels = np.concatenate([np.arange(100), np.arange(100)])
    hull = o._cached_sphere_hull('t_ro', q, labels)  # noqa: SLF001
    assert len(hull.edges) > 0


# ----------------------------------------------------------------------------- worker pool

def _small_evaluation(monkeypatch, inline_so_far: int):
    from cage_ros.engine import objects
    from cage_ros.engine.query import make_voxel_grid
    from cage_ros.engine.result import GridSpec
    from cage_ros.engine.rotations import quat_to_matrix

    parallel.shutdown(wait=True)
    monkeypatch.setenv('CAGE_ROS_WORKERS', '2')
    monkeypatch.setattr(parallel, '_inline_evaluated', inline_so_far)
    hand = Hand.paper().geometry()
    cube = objects.box([0.015] * 3)
    box = make_voxel_grid(hand, cube, GridSpec(voxel_size=0.004))
    rots = quat_to_matrix(o.grid(72).quaternions[:parallel.MIN_PARALLEL + 4])
    assert len(rots) < parallel.COLD_POOL_MIN
    serial = parallel.evaluate_slices(hand, cube, box, rots, workers=1)
    out = parallel.evaluate_slices(hand, cube, box, rots)
    assert [s.n_bounded for s in out] == [s.n_bounded for s in serial]
    assert all(np.array_equal(a.free_bits, b.free_bits) for a, b in zip(out, serial))


def test_a_small_evaluation_does_not_start_the_pool(monkeypatch):
    _small_evaluation(monkeypatch, inline_so_far=0)
    assert not parallel.pool_started()


def test_the_pool_starts_once_the_process_has_done_enough_work_itself(monkeypatch):
    try:
        _small_evaluation(monkeypatch, inline_so_far=parallel.COLD_POOL_MIN)
        assert parallel.pool_started()
    finally:
        parallel.shutdown(wait=True)
