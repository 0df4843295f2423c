"""
Messages ↔ engine types: the edge between ROS and the (ROS-free) caging engine.

Everything here is a plain function over message objects and numpy arrays; nothing
imports rclpy, so it is tested without a ROS graph.  The node (:mod:`cage_ros.ros.node`)
calls these at its edges.

Units: metres, radians (metres for prismatic joints), seconds; quaternions (x, y, z, w).

The rules of what is accepted (joint states, stamps, poses, service requests) are the
monitor's, stated once in :mod:`cage_ros.monitor.intake`; this module only converts.
"""

from __future__ import annotations

import dataclasses

from builtin_interfaces.msg import Time
from cage_ros_interfaces.msg import CageVerdict
from geometry_msgs.msg import Point, Pose, PoseArray
import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..engine.geometry import HandGeometry
from ..engine.objects import (
    from_indexed_mesh,
    from_primitive,
    MAX_MESH_TRIANGLES,
    MAX_MESH_VERTICES,
    MeshReport,
    ObjectShape,
    ShapeError,
)
from ..engine.result import CageResult, Verdict
from ..engine.rotations import quat_multiply, quat_to_matrix

#: most voxels drawn in the caged-region CUBE_LIST (a subsample beyond this)
DEFAULT_MAX_MARKER_VOXELS = 20_000


# ----------------------------------------------------------------------------- time


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds (≥ 0) → ``builtin_interfaces/Time``."""
    ns = max(int(ns), 0)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# ----------------------------------------------------------------------------- joints


# ----------------------------------------------------------------------------- poses


def pose_to_arrays(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """``geometry_msgs/Pose`` → ``(position (3,), quaternion (4,) x y z w)``, unchecked."""
    p, q = pose.position, pose.orientation
    return (np.array([p.x, p.y, p.z], dtype=float),
            np.array([q.x, q.y, q.z, q.w], dtype=float))


def arrays_to_pose(position, quaternion) -> Pose:
    """``position (3,)`` (m) and ``quaternion (4,)`` (x, y, z, w) → ``geometry_msgs/Pose``."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    (pose.orientation.x, pose.orientation.y, pose.orientation.z,
     pose.orientation.w) = (float(v) for v in quaternion)
    return pose


# ----------------------------------------------------------------------------- objects


def object_from_msg(primitive) -> ObjectShape:
    """``shape_msgs/SolidPrimitive`` → :class:`ObjectShape` (raises ``ShapeError``)."""
    return from_primitive(int(primitive.type), [float(d) for d in primitive.dimensions])


def mesh_from_msg(mesh, what: str = 'object_mesh') -> tuple[ObjectShape, MeshReport, tuple]:
    """
    ``shape_msgs/Mesh`` → ``(ObjectShape, MeshReport, key)``, with the checks of a mesh file.

    The vertices (m) are in the object's own frame: its origin is the reference point that
    an object pose places (as a ``moveit_msgs/CollisionObject`` mesh is placed by its pose;
    a mesh *file* is re-centred on its bounding box instead).  The counts are checked before
    anything is converted, so a huge message costs only its deserialisation.  ``key``
    identifies the geometry (for caches).  Raises ``ShapeError`` naming ``what``.
    """
    n_tri, n_vert = len(mesh.triangles), len(mesh.vertices)
    if n_tri == 0:
        raise ShapeError(f'{what} has no triangles')
    if n_tri > MAX_MESH_TRIANGLES:
        raise ShapeError(f'{what} has {n_tri} triangles; at most {MAX_MESH_TRIANGLES} are '
                         'supported '
                         '(simplify it first)')
    if n_vert > MAX_MESH_VERTICES:
        raise ShapeError(f'{what} has {n_vert} vertices; at most {MAX_MESH_VERTICES} are '
                         'supported '
                         '(simplify it first)')
    vertices, faces = mesh_to_arrays(mesh)
    obj, report = from_indexed_mesh(vertices, faces, source=what)
    shape = 'closed' if report.closed else 'open'
    obj = dataclasses.replace(obj, source=f'mesh from {what} ({n_tri} triangles, {shape})')
    key = ('mesh_msg', vertices.tobytes(), faces.tobytes())
    return obj, report, key


def mesh_to_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """``shape_msgs/Mesh`` → ``(vertices (V, 3) float, triangles (T, 3) int64)``, unchecked."""
    vertices = np.array([(p.x, p.y, p.z) for p in mesh.vertices], dtype=float).reshape(-1, 3)
    faces = np.array([tuple(t.vertex_indices) for t in mesh.triangles],
                     dtype=np.int64).reshape(-1, 3)
    return vertices, faces


def mesh_to_msg(vertices, faces):
    """Vertices (V, 3) in metres and triangles (T, 3) of vertex indices → ``shape_msgs/Mesh``."""
    from shape_msgs.msg import Mesh, MeshTriangle

    msg = Mesh()
    msg.vertices = [Point(x=float(x), y=float(y), z=float(z))
                    for x, y, z in np.asarray(vertices, float).reshape(-1, 3)]
    msg.triangles = [MeshTriangle(vertex_indices=[int(a), int(b), int(c)])
                     for a, b, c in np.asarray(faces).reshape(-1, 3)]
    return msg


def mesh_notes(report: MeshReport, what: str = 'object_mesh') -> str:
    """
    Return the reply's remark on an accepted mesh.

    What the engine does with an open mesh and with degenerate triangles; '' for a clean closed
    mesh.
    """
    return '; '.join(f'{what}: {note}' for note in report.notes())


# ----------------------------------------------------------------------------- frames


def transform_to_arrays(transform) -> tuple[np.ndarray, np.ndarray]:
    """``geometry_msgs/Transform`` → ``(translation (3,) m, rotation (4,) x y z w)``, unchecked."""
    t, r = transform.translation, transform.rotation
    return (np.array([t.x, t.y, t.z], dtype=float), np.array([r.x, r.y, r.z, r.w], dtype=float))


def apply_transform(translation, rotation, position, orientation) -> tuple[np.ndarray, np.ndarray]:
    """
    Return a pose in frame S expressed in frame T..

    Given the transform T←S (tf2's ``lookup_transform(T, S, …)``: ``translation`` (3,) m and unit
    ``rotation`` (x, y, z, w)): ``p_T = R·p_S + t``, ``q_T = r·q_S`` (renormalised).
    """
    r = np.asarray(rotation, float)
    norm = float(np.linalg.norm(r))
    if not (np.all(np.isfinite(r)) and abs(norm - 1.0) <= 1e-3):
        raise ValueError(f"the transform's rotation is not a unit quaternion: {r.tolist()}")
    r = r / norm
    t = np.asarray(translation, float)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"the transform's translation is not finite: {t.tolist()}")
    p = quat_to_matrix(r) @ np.asarray(position, float) + t
    q = quat_multiply(r, np.asarray(orientation, float))
    return p, q / np.linalg.norm(q)


# ----------------------------------------------------------------------------- verdicts


def verdict_to_msg(result: CageResult, frame_id: str, stamp: Time) -> CageVerdict:
    """Return a :class:`CageResult` as ``cage_ros_interfaces/CageVerdict``."""
    msg = CageVerdict()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.verdict = int(result.verdict)
    msg.certified = bool(result.certified)
    msg.free_components = int(result.free_components)
    msg.caged_volume = float(result.caged_volume)
    msg.orientation_samples = int(result.orientation_samples)
    msg.voxel_size = float(result.voxel_size)
    msg.escape_path = escape_path_msg(result.escape_path, frame_id, stamp)
    msg.compute_time = float(result.compute_time)
    msg.detail = result.detail
    return msg


def unknown_verdict(detail: str, frame_id: str, stamp: Time | None = None) -> CageVerdict:
    """Return an ``UNKNOWN`` verdict that says why there is no answer."""
    msg = CageVerdict()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.verdict = CageVerdict.UNKNOWN
    msg.detail = detail
    return msg


def escape_path_msg(path, frame_id: str, stamp: Time) -> PoseArray:
    """Return a list of ``(position (3,), quaternion (4,))`` as ``geometry_msgs/PoseArray``."""
    out = PoseArray()
    out.header.frame_id = frame_id
    out.header.stamp = stamp
    out.poses = [arrays_to_pose(p, q) for p, q in path]
    return out


VERDICT_NAMES = {int(v): v.name for v in Verdict}


def verdict_name(value: int) -> str:
    """``2`` → ``'ESCAPES'`` (the name of a CageVerdict constant)."""
    return VERDICT_NAMES.get(int(value), f'<{int(value)}>')


# ----------------------------------------------------------------------------- markers

_GREY = (0.65, 0.65, 0.7, 1.0)
_VERDICT_COLOURS = {
    Verdict.CAGED: (0.1, 0.75, 0.2, 0.85),
    Verdict.ESCAPES: (0.9, 0.2, 0.15, 0.85),
    Verdict.IN_COLLISION: (0.6, 0.1, 0.6, 0.85),
}
_UNDECIDED = (0.95, 0.8, 0.1, 0.85)
_CAGED_REGION = (0.2, 0.45, 1.0, 0.25)
_ESCAPE_PATH = (1.0, 0.35, 0.0, 1.0)
#: line width (m) of hand segments and the escape path in RViz
LINE_WIDTH = 0.0008


def _colour(rgba) -> ColorRGBA:
    r, g, b, a = rgba
    return ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))


def _points(xyz: np.ndarray) -> list[Point]:
    return [Point(x=float(x), y=float(y),
                  z=float(z)) for x, y, z in np.asarray(xyz, float).reshape(-1, 3)]


def convex_triangles(vertices: np.ndarray) -> np.ndarray:
    """
    Triangles (T, 3, 3) of the convex hull of ``vertices`` (V, 3); flat hulls are fanned.

    Points and segments give no triangles.
    """
    from scipy.spatial import ConvexHull

    pts = np.asarray(vertices, dtype=float).reshape(-1, 3)
    if len(pts) < 3:
        return np.zeros((0, 3, 3))
    centred = pts - pts.mean(axis=0)
    scale = max(float(np.abs(centred).max()), 1e-12)
    _, s, vt = np.linalg.svd(centred / scale, full_matrices=False)
    rank = int(np.sum(s > 1e-9))
    if rank < 2:
        return np.zeros((0, 3, 3))
    if rank == 2:
        ring = pts[ConvexHull(centred @ vt[:2].T).vertices]
        return np.stack([np.repeat(ring[:1], len(ring) - 2, axis=0), ring[1:-1], ring[2:]], axis=1)
    return pts[ConvexHull(pts).simplices]


def _marker(ns: str, mid: int, mtype: int, frame_id: str, stamp: Time, rgba) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = ns
    m.id = mid
    m.type = mtype
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.color = _colour(rgba)
    m.frame_locked = False
    return m


def build_markers(hand: HandGeometry, obj: ObjectShape, position, quaternion,
                  result: CageResult | None, frame_id: str, stamp: Time,
                  max_voxels: int = DEFAULT_MAX_MARKER_VOXELS) -> MarkerArray:
    """
    Build the RViz markers of one answer, all in ``frame_id`` (the hand's base frame).

    The array starts with a ``DELETEALL`` so that markers of an earlier answer (an escape
    path, a caged region) disappear.  Namespaces: ``hand`` (segments as a LINE_LIST,
    solid pieces as a TRIANGLE_LIST, spheres), ``object`` (coloured by verdict),
    ``caged_region`` (a translucent CUBE_LIST of voxel centres, at most ``max_voxels`` of
    them), ``escape_path`` (a LINE_STRIP of the object's reference point, and a LINE_LIST of
    the object's outline at a few poses along it).
    """
    out = MarkerArray()
    clear = Marker()
    clear.header.frame_id = frame_id
    clear.header.stamp = stamp
    clear.action = Marker.DELETEALL
    out.markers.append(clear)

    segments = [p.vertices for p in hand.pieces if p.is_segment]
    if segments:
        m = _marker('hand', 0, Marker.LINE_LIST, frame_id, stamp, _GREY)
        m.scale.x = LINE_WIDTH
        m.points = _points(np.concatenate(segments, axis=0))
        out.markers.append(m)
    solids = [convex_triangles(p.vertices) for p in hand.pieces if not p.is_segment]
    solids = [t for t in solids if len(t)]
    if solids:
        m = _marker('hand', 1, Marker.TRIANGLE_LIST, frame_id, stamp, _GREY)
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.points = _points(np.concatenate(solids, axis=0))
        out.markers.append(m)
    for k, (cx, cy, cz, r) in enumerate(np.asarray(hand.spheres, float).reshape(-1, 4)):
        m = _marker('hand', 2 + k, Marker.SPHERE, frame_id, stamp, _GREY)
        m.pose.position = Point(x=float(cx), y=float(cy), z=float(cz))
        m.scale.x = m.scale.y = m.scale.z = 2.0 * float(r)
        out.markers.append(m)

    out.markers.append(object_marker(obj, position, quaternion, result, frame_id, stamp))

    if result is not None and result.caged_voxels is not None and len(result.caged_voxels):
        centres = np.asarray(result.caged_voxels, float).reshape(-1, 3)
        if len(centres) > max_voxels > 0:
            centres = centres[np.linspace(0, len(centres) - 1, max_voxels).astype(int)]
        m = _marker('caged_region', 0, Marker.CUBE_LIST, frame_id, stamp, _CAGED_REGION)
        m.scale.x = m.scale.y = m.scale.z = float(result.voxel_size)
        m.points = _points(centres)
        out.markers.append(m)
    if result is not None and len(result.escape_path) >= 2:
        m = _marker('escape_path', 0, Marker.LINE_STRIP, frame_id, stamp, _ESCAPE_PATH)
        m.scale.x = 2 * LINE_WIDTH
        m.points = _points(np.array([p for p, _ in result.escape_path], dtype=float))
        out.markers.append(m)
        outlines = escape_path_outlines(obj, result.escape_path)
        if len(outlines):
            m = _marker('escape_path', 1, Marker.LINE_LIST, frame_id, stamp, _ESCAPE_PATH)
            m.scale.x = LINE_WIDTH
            m.points = _points(outlines)
            out.markers.append(m)
    return out


#: poses along an escape path at which the object's outline is drawn
PATH_OUTLINES = 5


def object_edges(obj: ObjectShape) -> np.ndarray:
    """
    Line-segment end points (2K, 3) of the object's outline in its own frame.

    The edges of its polytope parts (three great circles for a sphere).
    """
    from scipy.spatial import ConvexHull

    if obj.is_sphere:
        a = np.linspace(0.0, 2 * np.pi, 25)
        c, s_ = np.cos(a) * obj.radius, np.sin(a) * obj.radius
        z = np.zeros_like(a)
        rings = [np.stack(v, axis=1) for v in ((c, s_, z), (c, z, s_), (z, c, s_))]
        return np.concatenate([np.stack([r[:-1], r[1:]], axis=1).reshape(-1, 3) for r in rings])
    pairs = []
    for part in obj.parts:
        v = part.vertices
        if len(v) < 4 or len(part.face_normals) <= 2:  # a point, segment or flat polygon
            ring = np.roll(v, -1, axis=0)
            pairs.append(np.stack([v, ring], axis=1).reshape(-1, 3))
            continue
        hull = ConvexHull(v)
        edges = set()
        for tri in hull.simplices:
            for i in range(3):
                a, b = int(tri[i]), int(tri[(i + 1) % 3])
                edges.add((min(a, b), max(a, b)))
        idx = np.array(sorted(edges))
        pairs.append(v[idx].reshape(-1, 3))
    return np.concatenate(pairs) if pairs else np.zeros((0, 3))


def escape_path_outlines(obj: ObjectShape, path, count: int = PATH_OUTLINES) -> np.ndarray:
    """Return the object's outline (LINE_LIST points) at ``count`` poses spread along ``path``."""
    edges = object_edges(obj)
    if not len(edges) or len(path) < 2:
        return np.zeros((0, 3))
    picks = np.unique(np.linspace(0, len(path) - 1, min(count, len(path))).round().astype(int))
    out = []
    for k in picks:
        position, quaternion = path[k]
        out.append(edges @ quat_to_matrix(np.asarray(quaternion,
                                                     float)).T + np.asarray(position, float))
    return np.concatenate(out)


def object_marker(obj: ObjectShape, position, quaternion, result: CageResult | None,
                  frame_id: str, stamp: Time) -> Marker:
    """
    Return the object at its pose, coloured by the verdict.

    (green caged, red escapes, yellow otherwise).
    """
    rgba = _UNDECIDED if result is None else _VERDICT_COLOURS.get(result.verdict, _UNDECIDED)
    pose = arrays_to_pose(position, quaternion)
    primitive = {'box': Marker.CUBE, 'sphere': Marker.SPHERE, 'cylinder': Marker.CYLINDER}
    if obj.kind in primitive:
        m = _marker('object', 0, primitive[obj.kind], frame_id, stamp, rgba)
        m.pose = pose
        if obj.kind == 'box':
            m.scale.x, m.scale.y, m.scale.z = (float(d) for d in obj.dimensions)
        elif obj.kind == 'sphere':
            m.scale.x = m.scale.y = m.scale.z = 2.0 * float(obj.radius)
        else:  # cylinder: dimensions (height, radius), axis z
            h, r = obj.dimensions
            m.scale.x = m.scale.y = 2.0 * float(r)
            m.scale.z = float(h)
        return m
    # cone, mesh: triangles in the object frame, placed by the marker pose
    if len(obj.solid_triangles):
        tris = np.asarray(obj.solid_triangles, float)
    else:
        parts = [convex_triangles(p.vertices) for p in obj.parts]
        parts = [t for t in parts if len(t)]
        tris = np.concatenate(parts, axis=0) if parts else np.zeros((0, 3, 3))
    m = _marker('object', 0, Marker.TRIANGLE_LIST, frame_id, stamp, rgba)
    m.pose = pose
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.points = _points(tris)
    return m
