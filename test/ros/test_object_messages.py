"""
Objects from perception, without a ROS graph.

Shape_msgs/Mesh → object (the checks of mesh files), poses moved between frames by a transform, and
`cage-ros call`'s object_mesh_file.

The node's side (the service, the ~/object and ~/object_mesh topics, tf2) is in
test_node_objects.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip('shape_msgs')
from cage_ros.engine import objects  # noqa: E402, I100
from cage_ros.engine.objects import MAX_MESH_TRIANGLES, MAX_MESH_VERTICES, ShapeError  # noqa: E402
from cage_ros.ros.ros_convert import (  # noqa: E402
    apply_transform,
    mesh_from_msg,
    mesh_notes,
    mesh_to_arrays,
    mesh_to_msg,
)
from geometry_msgs.msg import Point  # noqa: E402
from shape_msgs.msg import Mesh, MeshTriangle  # noqa: E402
import trimesh  # noqa: E402


def cube_msg(edge: float = 0.02, centre=(0.0, 0.0, 0.0)) -> Mesh:
    """
    Return a closed cube of 8 vertices and 12 triangles.

    (trimesh's box, an independent maker).
    """
    box = trimesh.creation.box(extents=(edge, edge, edge))
    return mesh_to_msg(np.asarray(box.vertices) + np.asarray(centre), np.asarray(box.faces))


def test_cube_message_is_the_box():
    msg = cube_msg()
    assert len(msg.triangles) == 12 and len(msg.vertices) == 8
    obj, report, key = mesh_from_msg(msg)
    box = objects.box([0.02, 0.02, 0.02])
    assert obj.kind == 'mesh' and report.closed and report.degenerate == 0 and report.notes() == ()
    assert mesh_notes(report) == ''
    assert len(obj.solid_triangles) == 12                      # closed: its interior is solid
    assert obj.circumradius == pytest.approx(box.circumradius)
    assert obj.inradius == pytest.approx(box.inradius)         # the ball proof applies to it
    assert np.allclose(np.sort(np.unique(obj.vertices(), axis=0), axis=0),
                       np.sort(box.vertices(), axis=0))
    # the same geometry has the same key (caches), another one another key
    assert mesh_from_msg(cube_msg())[2] == key != mesh_from_msg(cube_msg(0.021))[2]


def test_message_origin_is_the_reference_point():
    """No re-centring: the mesh's origin is what object_pose places (a mesh file is centred)."""
    obj, _, _ = mesh_from_msg(cube_msg(centre=(0.03, 0.0, 0.0)))
    assert obj.circumradius == pytest.approx(math.sqrt(0.04 ** 2 + 2 * 0.01 ** 2))
    assert obj.inradius == 0.0                                 # the origin is outside the cube


def test_round_trip_and_triangle_soup():
    """3 vertices per triangle (as many reconstructions send) is the same closed cube."""
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    soup = np.asarray(box.vertices)[np.asarray(box.faces)].reshape(-1, 3)
    msg = mesh_to_msg(soup, np.arange(36).reshape(12, 3))
    v, f = mesh_to_arrays(msg)
    assert v.shape == (36, 3) and f.shape == (12, 3) and np.allclose(v, soup)
    obj, report, _ = mesh_from_msg(msg)
    assert report.closed and obj.inradius == pytest.approx(0.01)


def test_open_and_degenerate_meshes_are_taken_and_said():
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    obj, report, _ = mesh_from_msg(mesh_to_msg(v, f[:-2]))   # one face of the cube missing
    assert not report.closed and report.open_edges > 0
    assert len(obj.solid_triangles) == 0 and obj.inradius == 0.0   # a surface, no interior
    note = mesh_notes(report, 'object_mesh')
    assert note.startswith('object_mesh: the mesh is open') and 'surface without interior' in note
    # a zero-area sliver (three collinear vertices) and a triangle on one point
    v2 = np.vstack([v, [[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.01, 0.0, 0.0]]])
    f2 = np.vstack([f, [[8, 9, 10], [8, 8, 8]]])
    obj, report, _ = mesh_from_msg(mesh_to_msg(v2, f2))
    assert report.degenerate == 2 and report.triangles == 14
    assert '2 of its 14 triangles have zero area' in mesh_notes(report)
    segments = [p for p in obj.parts if len(p.vertices) == 2]
    assert len(segments) == 1 and np.allclose(sorted(segments[0].vertices[:, 0]), [0.0, 0.01])


@pytest.mark.parametrize('change, words', [
    (lambda v, f: (v, f[:0]), 'has no triangles'),
    (lambda v, f: (np.where(np.arange(len(v))[:, None] == 3, np.nan, v), f),
     'non-finite vertices'),
    (lambda v, f: (np.where(np.arange(len(v))[:, None] == 3, np.inf, v), f),
     'non-finite vertices'),
    (lambda v, f: (v, np.where(f == 7, 8, f)), 'refers to vertex 8, which does not exist'),
    (lambda v, f: (v * 1000, f), 'larger than 10 m are refused'),
    (lambda v, f: (v * [1, 1, 0], f), 'flat'),
])
def test_bad_meshes_are_refused(change, words):
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    v, f = change(np.asarray(box.vertices, float), np.asarray(box.faces))
    msg = mesh_to_msg(v, f)
    with pytest.raises(ShapeError, match=words) as info:
        mesh_from_msg(msg, 'object_mesh')
    assert str(info.value).startswith('object_mesh') and '\n' not in str(info.value)


def test_size_limits_are_checked_before_converting():
    """Counts first: a huge message is refused without building arrays from it."""
    many = Mesh()
    tri = MeshTriangle(vertex_indices=[0, 1, 2])
    many.triangles = [tri] * (MAX_MESH_TRIANGLES + 1)
    many.vertices = [Point(), Point(x=1.0), Point(y=1.0)]
    with pytest.raises(ShapeError,
                       match=f'{MAX_MESH_TRIANGLES + 1} triangles; at most {MAX_MESH_TRIANGLES}'):
        mesh_from_msg(many)
    wide = Mesh()
    wide.triangles = [tri]
    wide.vertices = [Point()] * (MAX_MESH_VERTICES + 1)
    with pytest.raises(ShapeError, match=f'{MAX_MESH_VERTICES + 1} vertices; at most'):
        mesh_from_msg(wide)


def test_mesh_file_arrays_are_the_file_object(tmp_path):
    """
    read_mesh_arrays gives exactly the object of the object_mesh parameter.

    read_mesh_arrays (what cage-ros call sends) is exactly the object the node's object_mesh
    parameter makes: scaled, centred on its bounding box.
    """
    box = trimesh.creation.box(extents=(20.0, 10.0, 5.0))
    box.apply_translation([100.0, 0.0, 0.0])
    path = tmp_path / 'part.stl'
    box.export(path)
    v, f, closed = objects.read_mesh_arrays(path, 0.001)
    assert closed and np.allclose(v.min(axis=0), [-0.01, -0.005, -0.0025])
    from_file = objects.mesh(path, 0.001)
    from_msg, report, _ = mesh_from_msg(mesh_to_msg(v, f))
    assert report.closed
    assert from_msg.circumradius == pytest.approx(from_file.circumradius)
    assert from_msg.inradius == pytest.approx(from_file.inradius)
    assert np.allclose(from_msg.solid_triangles, from_file.solid_triangles)


# ----------------------------------------------------------------------------- frames


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])


def test_apply_transform_matches_homogeneous_matrices():
    """T_base_camera · T_camera_object, computed independently with scipy's rotations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    for _ in range(20):
        t, r = rng.normal(size=3), Rotation.random(random_state=rng).as_quat()
        p, q = rng.normal(size=3), Rotation.random(random_state=rng).as_quat()
        p2, q2 = apply_transform(t, r, p, q)
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = Rotation.from_quat(r).as_matrix(), t
        n = np.eye(4)
        n[:3, :3], n[:3, 3] = Rotation.from_quat(q).as_matrix(), p
        want = m @ n
        assert np.allclose(p2, want[:3, 3])
        assert np.allclose(Rotation.from_quat(q2).as_matrix(), want[:3, :3])
        assert np.linalg.norm(q2) == pytest.approx(1.0)
    # a quarter turn about z carries x onto y
    p, q = apply_transform([0, 0, 0.01], _quat([0, 0, 1], math.pi / 2), [0.02, 0, 0], [0, 0, 0, 1])
    assert np.allclose(p, [0, 0.02, 0.01]) and np.allclose(np.abs(q),
                                                           np.abs(_quat([0, 0, 1], math.pi / 2)))


def test_bad_transforms_are_refused():
    with pytest.raises(ValueError, match='not a unit quaternion'):
        apply_transform([0, 0, 0], [0, 0, 0, 0], [0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(ValueError, match='translation is not finite'):
        apply_transform([0, math.nan, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0, 1])


# ----------------------------------------------------------------------------- cage-ros call


def test_call_object_mesh_file(tmp_path):
    from cage_ros.ros.call_cli import fill_message, parse_yaml, RequestError, take_mesh_file
    from cage_ros_interfaces.srv import CheckCage

    path = tmp_path / 'cube_mm.stl'
    trimesh.creation.box(extents=(20.0, 20.0, 20.0)).export(path)
    values, mesh = take_mesh_file(parse_yaml(f'{{object_mesh_file: {path}, object_mesh_scale: '
                                             '0.001, '
                                             'nominal: true}'))
    assert values == {'nominal': True} and len(mesh.triangles) == 12
    obj, report, _ = mesh_from_msg(mesh)
    assert report.closed and obj.inradius == pytest.approx(0.01)
    # the YAML form of the same field works too (the generic filler)
    req = fill_message(CheckCage.Request(), parse_yaml(
        '{object_mesh: {vertices: [{x: 0.0}, {x: 0.01}, {y: 0.01}], triangles: [{vertex_indices: '
        '[0, 1, 2]}]}}'))
    assert len(req.object_mesh.triangles) == 1 and req.object_mesh.vertices[1].x == 0.01
    for text, words in [
        (f"{{object_mesh_file: {tmp_path / 'missing.stl'}}}",
         'object_mesh_file: mesh file not found'),
        (f'{{object_mesh_file: {tmp_path}/x.glb}}', 'not supported'),
        (f'{{object_mesh_file: {path}, object_mesh_scale: 0}}',
         'object_mesh_scale: expected a finite'),
        (f'{{object_mesh_file: {path}, object_mesh: {{}}}}', 'not both'),
        ('{object_mesh_scale: 0.001}', 'without object_mesh_file'),
        ('{object_mesh_file: [1]}', 'expected a file name'),
    ]:
        with pytest.raises(RequestError, match=words):
            take_mesh_file(parse_yaml(text))
