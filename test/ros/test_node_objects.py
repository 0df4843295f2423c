"""
cage_node and objects from perception.

A shape_msgs/Mesh in the CheckCage request, the ~/object and ~/object_mesh topics that replace the
monitored object, poses in other frames.

The mesh what-if queries go over DDS (the helper's client); the paper hand and the 0.020 m
cube given as a 12-triangle mesh must get the verdicts of the box.  The tf2 path is tested
with a stand-in buffer (tf2_ros is not in the PyPI wheels), the refusal without tf2 for real.
"""

from __future__ import annotations

from node_harness import (  # noqa: F401 (watchdog: an autouse fixture)
    Cage,
    CLOSED,
    diagnostics_values,
    OPEN,
    wait_until,
    watchdog,
)
import numpy as np
import pytest

pytest.importorskip('rclpy')
from cage_ros.ros import node as node_module  # noqa: E402, I100
from cage_ros.ros.node import OBJECT_QOS  # noqa: E402
from cage_ros.ros.ros_convert import mesh_to_msg  # noqa: E402
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402
from geometry_msgs.msg import Point, PoseStamped, TransformStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from shape_msgs.msg import Mesh, SolidPrimitive  # noqa: E402
import trimesh  # noqa: E402

CAGED, ESCAPES, UNKNOWN = CageVerdict.CAGED, CageVerdict.ESCAPES, CageVerdict.UNKNOWN


def cube_mesh(edge: float = 0.02) -> Mesh:
    """Return the cube as 8 vertices and 12 triangles (trimesh's box), centred on its origin."""
    box = trimesh.creation.box(extents=(edge, edge, edge))
    return mesh_to_msg(np.asarray(box.vertices), np.asarray(box.faces))


def box_primitive(edge: float = 0.02) -> SolidPrimitive:
    return SolidPrimitive(type=SolidPrimitive.BOX, dimensions=[edge, edge, edge])


# ---------------------------------------------------------------------------- the service

#: mesh objects get no symmetry reduction and are rasterised triangle by triangle: the
#: paper's nominal test on 576 orientations takes minutes for the cube mesh (the box: 20
#: orientations), while the certified test proves both postures within a second or two.
#: A generous time budget keeps a loaded machine from turning a proof into UNCERTAIN.
CERTIFIED = {'mode': 'certified', 'time_budget': 30.0}
#: a sphere that overlaps the closed hand: IN_COLLISION at once, whatever the posture
BIG_SPHERE = SolidPrimitive(type=SolidPrimitive.SPHERE, dimensions=[0.03])
IN_COLLISION = CageVerdict.IN_COLLISION


def test_mesh_what_if_agrees_with_the_box(make_cage):
    """
    Over DDS.

    The paper hand, closed and open, with the cube as a box and as a 12-triangle mesh: the same
    certified verdicts.
    """
    c = make_cage(**CERTIFIED)
    for joints, want in ((CLOSED, CAGED), (OPEN, ESCAPES)):
        as_box = c.call(c.request(joints=joints, object=box_primitive(), nominal=False))
        as_mesh = c.call(c.request(joints=joints, object_mesh=cube_mesh(), nominal=False))
        assert as_box.success and as_mesh.success, (as_box.message, as_mesh.message)
        assert as_mesh.message == ''                      # a clean closed mesh: nothing to say
        for res in (as_box, as_mesh):
            assert res.verdict.verdict == want and res.verdict.certified, res.verdict.detail
        if want == ESCAPES:
            assert len(as_mesh.verdict.escape_path.poses) >= 2  # the proof, checked by the engine
    # object_mesh wins over object when it has triangles
    both = c.call(c.request(joints=CLOSED, object=BIG_SPHERE, object_mesh=cube_mesh(),
                            nominal=False))
    assert both.success and both.verdict.verdict == CAGED, both.verdict.detail
    # vertices without triangles: object is used, and the reply says so
    empty = cube_mesh()
    empty.triangles = []
    res = c.call(c.request(joints=CLOSED, object=BIG_SPHERE, object_mesh=empty, nominal=False))
    assert res.success and res.verdict.verdict == IN_COLLISION, res.verdict.detail
    assert '8 vertices but no triangles: ignored, object used' in res.message


def test_open_mesh_is_answered_and_said(make_cage):
    c = make_cage(**CERTIFIED)
    shell = cube_mesh()
    shell.triangles = shell.triangles[:-2]
    res = c.call(c.request(joints=OPEN, object_mesh=shell, nominal=False))
    assert res.success and res.verdict.verdict == ESCAPES, res.message
    assert (
        res.message.startswith('object_mesh: the mesh is open')
        and 'without interior' in res.message
    )


def test_bad_mesh_requests_are_refused(make_cage):
    c = make_cage()
    nan = cube_mesh()
    nan.vertices[2] = Point(x=float('nan'))
    bad_index = cube_mesh()
    bad_index.triangles[5].vertex_indices[1] = 99
    flat = mesh_to_msg(np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]], float),
                       np.array([[0, 1, 2]]))
    for mesh, words in ((nan, 'object_mesh has non-finite vertices'),
                        (bad_index, 'refers to vertex 99, which does not exist (8 vertices)'),
                        (flat, 'object_mesh is flat')):
        res = c.call(c.request(joints=CLOSED, object_mesh=mesh))
        assert not res.success and words in res.message, res.message
        assert res.verdict.verdict == UNKNOWN
    assert c.node.stats().queries_refused == 3


# ---------------------------------------------------------------------------- the topics


def _object_publishers(helper, name):
    return (helper.create_publisher(SolidPrimitive, f'/{name}/object', OBJECT_QOS),
            helper.create_publisher(Mesh, f'/{name}/object_mesh', OBJECT_QOS))


def _subscribed(prim_pub, mesh_pub):
    wait_until(lambda: mesh_pub.get_subscription_count() and prim_pub.get_subscription_count(),
               10, 'the node to subscribe to its object topics')


def test_mesh_on_the_topic_replaces_the_monitored_object(make_cage, helper):
    """
    The node monitors a 0.03 m sphere (it overlaps the closed hand).

    The 0.020 m cube arrives as a mesh on ~/object_mesh: the verdict becomes CAGED; a parameter
    change other than the object's keeps the mesh; a SolidPrimitive on ~/object replaces it; the
    object parameters win again once they are set.
    """
    c = make_cage(object_type='sphere', object_dimensions=[0.03], **CERTIFIED)
    prim_pub, mesh_pub = _object_publishers(helper, c.name)
    try:
        _subscribed(prim_pub, mesh_pub)
        assert c.verdict_for(c.publish(CLOSED)).verdict == IN_COLLISION
        mesh_pub.publish(cube_mesh())
        c.wait_stats(lambda s: s.objects_accepted == 1, 30, 'the mesh to be accepted')
        v = c.verdicts.wait_for(lambda ms: ms[-1].verdict == CAGED and ms[-1], 60,
                                'CAGED for the mesh')
        assert v.certified
        assert c.node.config.obj.kind == 'mesh' and diagnostics_values(c.node)['object'] == \
            'mesh from ~/object_mesh (12 triangles, closed)'
        assert c.node.set_parameters([Parameter('pose_tolerance', value=0.0002)])[0].successful
        assert c.node.config.obj.kind == 'mesh'
        prim_pub.publish(BIG_SPHERE)
        c.wait_stats(lambda s: s.objects_accepted == 2, 30, 'the sphere to be accepted')
        c.verdicts.wait_for(lambda ms: ms[-1].verdict == IN_COLLISION, 60,
                            'IN_COLLISION for the sphere')
        assert c.node.config.obj.kind == 'sphere' and c.node.config.obj_key[0] == 'topic'
        assert c.node.set_parameters_atomically([Parameter('object_type', value='box'),
                                                 Parameter('object_dimensions',
                                                           value=[0.02, 0.02, 0.02])]).successful
        assert c.node.config.obj.kind == 'box' and c.node.config.obj_key[0] == 'primitive'
        c.verdicts.wait_for(lambda ms: ms[-1].verdict == CAGED, 60,
                            "CAGED for the parameters' cube")
    finally:
        helper.destroy_publisher(prim_pub)
        helper.destroy_publisher(mesh_pub)


def test_object_published_before_the_node_starts_is_received(g, helper):
    """Transient local on purpose: the perception node published once, before cage_node started."""
    name = 'cage_latched_object'
    prim_pub, mesh_pub = _object_publishers(helper, name)
    mesh_pub.publish(cube_mesh())
    c = Cage(g, helper, name, object_type='sphere', object_dimensions=[0.03], **CERTIFIED)
    try:
        c.wait_stats(lambda s: s.objects_accepted == 1, 30, 'the latched mesh to arrive')
        assert c.node.config.obj.kind == 'mesh'
        c.publish(CLOSED)
        c.verdicts.wait_for(lambda ms: ms[-1].verdict == CAGED, 60, 'CAGED for the latched mesh')
    finally:
        helper.destroy_publisher(prim_pub)
        helper.destroy_publisher(mesh_pub)
        c.close()


def test_bad_objects_on_the_topics_are_refused_and_the_state_kept(make_cage, helper):
    c = make_cage()
    prim_pub, mesh_pub = _object_publishers(helper, c.name)
    try:
        _subscribed(prim_pub, mesh_pub)
        assert c.verdict_for(c.publish(CLOSED)).verdict == CAGED
        before = c.node.config
        nan = cube_mesh()
        nan.vertices[0] = Point(z=float('inf'))
        bad_index = cube_mesh()
        bad_index.triangles[0].vertex_indices[0] = 8
        no_triangles = Mesh(vertices=cube_mesh().vertices)
        cases = [(mesh_pub, nan, '~/object_mesh has non-finite vertices'),
                 (mesh_pub, bad_index, '~/object_mesh: a triangle refers to vertex 8'),
                 (mesh_pub, no_triangles, '~/object_mesh has no triangles'),
                 (mesh_pub, cube_mesh(20.0), 'larger than 10 m are refused'),
                 (prim_pub, SolidPrimitive(type=SolidPrimitive.BOX, dimensions=[0.02, -1.0, 0.02]),
                  '~/object: box: dimensions must be finite and > 0'),
                 (prim_pub, SolidPrimitive(type=SolidPrimitive.PRISM, dimensions=[0.02, 0.02]),
                  '~/object: unsupported SolidPrimitive type 5')]
        for k, (pub, msg, words) in enumerate(cases, start=1):
            pub.publish(msg)
            c.wait_stats(lambda s, k=k: s.objects_refused == k, 30, f'refusal {k} ({words})')
            refusal = diagnostics_values(c.node)['last_refusal']
            assert words in refusal and refusal.endswith('is kept'), refusal
            assert c.node.config is before                 # the old object, the same configuration
        # an object whose grid would not fit memory_budget is refused too, the cube kept
        # (the box needs about 65 MiB here, the 0.020 m cube as a mesh 71, a 0.8 m one 74)
        assert c.node.set_parameters([Parameter('memory_budget', value=72 << 20)])[0].successful
        before = c.node.config
        mesh_pub.publish(cube_mesh(0.8))
        c.wait_stats(lambda s: s.objects_refused == len(cases) + 1, 30,
                     "the too-large grid's refusal")
        assert 'more than memory_budget' in diagnostics_values(c.node)['last_refusal']
        assert c.node.config is before and c.node.stats().objects_accepted == 0
        assert c.node.stats().internal_errors == 0
        # the monitor still answers with the old object
        assert c.verdict_for(c.publish(OPEN)).verdict == ESCAPES
    finally:
        helper.destroy_publisher(prim_pub)
        helper.destroy_publisher(mesh_pub)


# ---------------------------------------------------------------------------- other frames


class StandInBuffer:
    """
    What tf2_ros.Buffer offers the node.

    ``lookup_transform(target_frame, source_frame, time, timeout)`` →
    ``geometry_msgs/TransformStamped``; it knows ``camera`` in ``hand_base`` (0.015 m above the
    palm, turned a quarter about z) and records each call.
    """

    def __init__(self):
        self.calls = []

    def lookup_transform(self, target_frame, source_frame, time, timeout):
        self.calls.append((target_frame, source_frame, time, timeout))
        if source_frame != 'camera':
            raise LookupError(f'"{source_frame}" passed to lookupTransform argument source_frame '
                              'does not exist.')
        tf = TransformStamped()
        tf.header.frame_id, tf.child_frame_id = target_frame, source_frame
        tf.transform.translation.z = 0.015
        s = np.sqrt(0.5)
        tf.transform.rotation.z, tf.transform.rotation.w = s, s
        return tf


def _pose(frame: str, x=0.0, y=0.0, z=0.0, stamp_ns: int = 0) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
    msg.pose.orientation.w = 1.0
    return msg


def test_pose_in_another_frame_is_transformed_with_the_buffer(g):
    from cage_ros.ros.node import CageNode
    from node_harness import FAST_PARAMS

    buffer = StandInBuffer()
    params = {**FAST_PARAMS, 'transform_timeout': 0.25}
    node = g.add(CageNode('cage_tf', tf_buffer=buffer, context=g.context,
                          parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]))
    try:
        # the monitored pose: camera (0.001, 0, 0) → base (0, 0.001, 0.015)
        outcome, reason = node.take_object_pose(_pose('camera', x=0.001, stamp_ns=5_000_000_123))
        assert outcome == 'accepted', reason
        position, orientation = node.object_pose()
        assert np.allclose(position, [0.0, 0.001, 0.015])
        assert np.allclose(np.abs(orientation), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
        target, source, time, timeout = buffer.calls[-1]
        assert (target, source) == ('hand_base', 'camera')
        assert time.nanoseconds == 5_000_000_123 and timeout.nanoseconds == 250_000_000
        # a query in the camera frame: the cube at the camera's origin is the cube at z = 0.015
        n = len(buffer.calls)
        res = node.answer(_request(node, 'camera', z=0.0))
        assert len(buffer.calls) == n + 1 and buffer.calls[-1][:2] == ('hand_base', 'camera')
        direct = node.answer(_request(node, 'hand_base', z=0.015))
        assert res.success and direct.success, res.message
        assert res.verdict.verdict == direct.verdict.verdict == CAGED
        # an unknown frame: refused with tf2's reason, the pose kept
        outcome, reason = node.take_object_pose(_pose('nowhere'))
        assert outcome == 'refused' and "cannot transform the pose from 'nowhere'" in reason
        assert 'waited up to 0.25 s' in reason and 'does not exist' in reason
        assert np.allclose(node.object_pose()[0], [0.0, 0.001, 0.015])
        res = node.answer(_request(node, 'nowhere', z=0.0))
        assert (
            not res.success
            and "object_pose: cannot transform the pose from 'nowhere'" in res.message
        )
        # the base frame (or none) needs no lookup
        n = len(buffer.calls)
        assert node.take_object_pose(_pose('hand_base', z=0.015))[0] == 'accepted'
        assert node.take_object_pose(_pose('',
                                           z=0.015))[0] == 'accepted' and len(buffer.calls) == n
    finally:
        g.executor.remove_node(node)
        g.nodes.remove(node)
        node.destroy_node()


def _request(node, frame: str, z: float):
    from cage_ros_interfaces.srv import CheckCage
    from node_harness import joint_state

    req = CheckCage.Request()
    req.object_pose = _pose(frame, z=z)
    req.joint_state = joint_state(CLOSED)
    req.nominal = True
    return req


@pytest.mark.skipif(node_module.tf2_ros is not None,
                    reason='tf2_ros is installed: poses are transformed')
def test_other_frames_are_refused_without_tf2(make_cage):
    """These wheels have no tf2_ros: a pose in another frame is refused, saying so."""
    c = make_cage()
    outcome, reason = c.node.take_object_pose(_pose('camera', z=0.015))
    assert outcome == 'refused' and 'tf2_ros is not installed' in reason
    assert "base frame 'hand_base'" in reason
    res = c.call(c.request(joints=CLOSED, object_pose=_pose('camera', z=0.015)))
    assert not res.success and 'tf2_ros is not installed' in res.message
