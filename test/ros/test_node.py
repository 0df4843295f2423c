"""
cage_node in-process: intake, outputs, the CheckCage service and its refusals, parameters.

Each test gets a fresh CageNode (its own name and joint_states topic) in one rclpy context
spinning in a background thread; waits are bounded and fail with what they waited for.
The grid is 2 mm x 576 orientations (about 0.2 s a query).
"""

from __future__ import annotations

import math
from pathlib import Path
import re

from cage_ros.ros.ros_convert import stamp_to_ns
from node_harness import (  # noqa: F401 (watchdog: an autouse fixture)
    Cage,
    CLOSED,
    HALF,
    joint_state,
    OPEN,
    PAPER_JOINTS,
    wait_until,
    watchdog,
)
import pytest

rclpy = pytest.importorskip('rclpy')
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402, I100
from rclpy.parameter import Parameter  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CAGED, ESCAPES, UNKNOWN = CageVerdict.CAGED, CageVerdict.ESCAPES, CageVerdict.UNKNOWN


@pytest.fixture
def cage(make_cage) -> Cage:
    return make_cage()


@pytest.fixture
def closed_cage(make_cage) -> Cage:
    """Return a node that has received the closed posture and published CAGED for it."""
    c = make_cage()
    v = c.verdict_for(c.publish(CLOSED))
    assert v.verdict == CAGED, v.detail
    return c


# ---------------------------------------------------------------------------- plain rules
# (the intake rules and the configuration: test/monitor/test_intake.py)


def test_markers_of_every_kind():
    """
    Escape path as a LINE_STRIP when there is one.

    Meshes and cones as triangles; the caged region subsampled to max_voxels.
    """
    from builtin_interfaces.msg import Time
    from cage_ros.engine import objects
    from cage_ros.engine.result import CageResult, Verdict
    from cage_ros.model.hand import Hand
    from cage_ros.ros.ros_convert import build_markers
    import numpy as np
    from visualization_msgs.msg import Marker

    hand = Hand.paper().geometry()
    path = [(np.array([0.0, 0.0, 0.015]), np.array([0.0, 0.0, 0.0, 1.0])),
            (np.array([0.0, 0.0, 0.08]), np.array([0.0, 0.0, 0.0, 1.0]))]
    escapes = CageResult(Verdict.ESCAPES, True, 1, 0.0, 480, 20, 0.002, 'certified',
                         escape_path=path)
    mesh = objects.mesh(ROOT / 'cage_ros' / 'data' / 'hands' / 'paper_palm.stl')
    for obj, kind in ((mesh, Marker.TRIANGLE_LIST),
                      (objects.from_primitive(4, [0.02, 0.01]), Marker.TRIANGLE_LIST),
                      (objects.from_primitive(3, [0.02, 0.01]), Marker.CYLINDER),
                      (objects.from_primitive(2, [0.01]), Marker.SPHERE)):
        arr = build_markers(hand, obj, [0, 0, 0.015], [0, 0, 0, 1], escapes, 'hand_base', Time())
        types = {m.ns: m for m in arr.markers if m.action == Marker.ADD}
        assert types['object'].type == kind
        line = next(
            m for m in arr.markers if m.ns == 'escape_path' and m.type == Marker.LINE_STRIP
        )
        assert [p.z for p in line.points] == [0.015, 0.08]
        outline = next(
            m for m in arr.markers if m.ns == 'escape_path' and m.type == Marker.LINE_LIST
        )
        assert len(outline.points) % 2 == 0 and len(outline.points) >= 4
        # the outline is drawn at the path's poses: at the start and at the end
        zs = np.array([p.z for p in outline.points])
        assert zs.min() < 0.015 < zs.max() and np.any(zs > 0.06)
        assert 'caged_region' not in types
    caged = CageResult(Verdict.CAGED, False, 2, 1e-6, 480, 20, 0.001, 'nominal',
                       caged_voxels=np.random.default_rng(0).random((5000, 3)) * 0.01)
    arr = build_markers(hand, mesh, [0, 0, 0.015], [0, 0, 0, 1], caged, 'hand_base', Time(),
                        max_voxels=1000)
    region = next(m for m in arr.markers if m.ns == 'caged_region')
    assert (
        region.type == Marker.CUBE_LIST and len(region.points) == 1000 and region.scale.x == 0.001
    )
    assert not any(m.ns == 'escape_path' for m in arr.markers)


def test_parameters_are_documented():
    """README.md has a row for every parameter, with its default."""
    from cage_ros.ros.node import PARAMETERS
    import yaml

    doc = (ROOT / 'README.md').read_text()
    rows = {line.split('|')[1].strip().strip('`'): line for line in doc.splitlines()
            if line.startswith('| `')}
    for spec in PARAMETERS:
        row = rows.get(spec.name)
        assert row is not None, f'README.md has no row for parameter {spec.name}'
        shown = yaml.safe_load(row.split('|')[3].strip().strip('`'))
        assert shown == spec.default or (shown == "''" and spec.default == ''), (
            f'parameter {spec.name}: the docs say {shown!r}, the node {spec.default!r}')
    assert set(rows) >= {p.name for p in PARAMETERS}


# ---------------------------------------------------------------------------- intake


def test_intake_merges_partial_messages_and_ignores_unknown_joints(cage):
    first, second = PAPER_JOINTS[:16], PAPER_JOINTS[16:]
    s1 = cage.publish({j: CLOSED[j] for j in first},
                      extra={'arm_shoulder': 0.3, 'arm_elbow': -1.0})
    v = cage.verdict_for(s1)
    assert v.verdict == UNKNOWN and "waiting for 16 of the hand's 32 joints" in v.detail, v.detail
    merged = cage.node.joint_positions()
    assert set(merged) == set(first), 'unknown joints must be ignored, the others merged'
    s2 = cage.publish({j: CLOSED[j] for j in second})
    v = cage.verdict_for(s2)
    assert v.verdict == CAGED and v.free_components == 2, v.detail
    assert cage.node.joint_positions() == pytest.approx(CLOSED)
    # a message covering a few joints only updates those
    s3 = cage.publish({j: 0.0 for j in PAPER_JOINTS[:4]})
    cage.wait_stats(lambda s: s.joint_states_accepted == 3, 5, 'the third message to be accepted')
    merged = cage.node.joint_positions()
    assert all(merged[j] == 0.0 for j in PAPER_JOINTS[:4])
    assert all(merged[j] == CLOSED[j] for j in PAPER_JOINTS[4:])
    assert cage.verdict_for(s3).verdict in (CAGED, ESCAPES, CageVerdict.UNCERTAIN)


def test_intake_refuses_nan_and_mismatched_lengths(closed_cage):
    c = closed_cage
    before = c.node.joint_positions()
    refused0 = c.node.stats().joint_states_refused
    bad = {**OPEN, PAPER_JOINTS[5]: float('nan')}
    c.publish(bad)
    c.wait_stats(lambda s: s.joint_states_refused == refused0 + 1, 5,
                 'the NaN message to be refused')
    c.publish({**OPEN, PAPER_JOINTS[0]: float('inf')})
    c.wait_stats(lambda s: s.joint_states_refused == refused0 + 2, 5,
                 'the inf message to be refused')
    msg = joint_state(OPEN, c.next_stamp())
    msg.position = list(msg.position)[:-1]  # 32 names, 31 positions
    c.publish_raw(msg)
    c.wait_stats(lambda s: s.joint_states_refused == refused0 + 3, 5,
                 'the short message to be dropped')
    assert c.node.joint_positions() == before, 'a refused message must not change the state'
    # the node still works: the open posture is taken and computed
    v = c.verdict_for(c.publish(OPEN))
    assert v.verdict == ESCAPES and v.free_components == 1, v.detail


def test_verdict_changes_are_counted_once_each(make_cage):
    """The node logs one line per verdict change: repeated answers are not changes."""
    c = make_cage()
    c.verdict_for(c.publish(CLOSED))
    c.verdict_for(c.publish({j: q + 0.01 for j, q in CLOSED.items()}))  # still CAGED
    assert c.node.stats().verdict_changes == 1  # UNKNOWN -> CAGED
    c.verdict_for(c.publish(OPEN))
    assert c.node.stats().verdict_changes == 2  # -> ESCAPES


def test_small_motions_below_tolerance_do_not_recompute(make_cage):
    c = make_cage(joint_tolerance=0.01)
    c.verdict_for(c.publish(CLOSED))
    n0 = c.node.stats().computations
    accepted = c.node.stats().joint_states_accepted
    c.publish({j: q + 0.005 for j, q in CLOSED.items()})  # below the tolerance
    c.wait_stats(lambda s: s.joint_states_accepted == accepted + 1, 5,
                 'the small motion to be accepted')
    s_big = c.publish({j: q + 0.02 for j, q in CLOSED.items()})  # above it
    v = c.verdict_for(s_big)
    assert c.node.stats().computations == n0 + 1, (
        'only the motion beyond the tolerance is computed'
    )
    assert v.verdict == CAGED


def test_monitor_in_certified_mode_publishes_proofs(make_cage):
    """
    The node's default mode.

    CAGED proved for the closed hand, ESCAPES with a checked path for the open one, and the path on
    ~/verdict.
    """
    from cage_ros.ros.node import PARAMETERS

    assert {p.name: p.default for p in PARAMETERS}['mode'] == 'certified'
    c = make_cage(mode='certified', voxel_size=0.001)
    v = c.verdict_for(c.publish(CLOSED), timeout=60)
    assert v.verdict == CAGED and v.certified, v.detail
    assert len(v.escape_path.poses) == 0
    v = c.verdict_for(c.publish(OPEN), timeout=60)
    assert v.verdict == ESCAPES and v.certified, v.detail
    assert len(v.escape_path.poses) >= 2 and v.escape_path.header.frame_id == 'hand_base'
    first = v.escape_path.poses[0].position
    assert (first.x, first.y,
            first.z) == pytest.approx((0.0, 0.0, 0.015)), 'the path starts at the object'


def test_quick_uncertain_answer_is_refined_when_the_state_holds(make_cage):
    """
    An UNCERTAIN quick answer is computed again with the time budget.

    A quick first answer (here a budget too short to prove anything) that is UNCERTAIN is
    computed again with time_budget while the state holds, and the proof published with the
    same stamp; a hand that keeps publishing the same posture does not prevent that.
    """
    c = make_cage(mode='certified', object_dimensions=[0.015] * 3, quick_time_budget=0.001,
                  time_budget=30.0)
    stamp = c.publish(CLOSED)
    quick = c.verdict_for(stamp, timeout=60)
    c.publish(CLOSED)  # a hand holding still keeps publishing: not a newer state
    found = c.verdicts.wait_for(
        lambda ms: [m for m in ms if stamp_to_ns(m.header.stamp) == stamp and m.certified],
        60, 'the refined verdict')
    answers = [m for m in c.verdicts.snapshot() if stamp_to_ns(m.header.stamp) == stamp]
    assert answers[0] is quick or answers[0] == quick
    assert quick.verdict == CageVerdict.UNCERTAIN and not quick.certified, quick.detail
    assert found[-1].verdict == ESCAPES and len(found[-1].escape_path.poses) >= 2, found[-1].detail
    assert c.node.stats().refinements == 1


def test_quick_answer_that_proves_something_is_not_refined(make_cage):
    c = make_cage(mode='certified', quick_time_budget=0.5, time_budget=30.0)
    v = c.verdict_for(c.publish(CLOSED), timeout=60)
    assert v.verdict == CAGED and v.certified, v.detail
    c.wait_stats(lambda s: s.computations == 1, 5, 'one computation')
    assert c.node.stats().refinements == 0


# ---------------------------------------------------------------------------- outputs


def test_outputs_verdict_components_markers_diagnostics(closed_cage, helper):
    from cage_ros.ros.node import LATEST_STATE_QOS
    from diagnostic_msgs.msg import DiagnosticArray
    from node_harness import Recorder
    from visualization_msgs.msg import Marker

    c = closed_cage
    c.components.wait_for(lambda ms: ms and ms[-1].data == 2, 5, 'free_components 2')
    markers = c.markers.wait_for(lambda ms: ms and ms[-1], 5, 'markers')
    by_ns = {(m.ns, m.type): m for m in markers.markers if m.action == Marker.ADD}
    assert markers.markers[0].action == Marker.DELETEALL
    hand = by_ns[('hand', Marker.LINE_LIST)]
    assert len(hand.points) == 2 * 32, 'one segment per finger link (8 fingers x 4 links)'
    assert ('hand', Marker.TRIANGLE_LIST) in by_ns, 'the palm plate'
    obj = by_ns[('object', Marker.CUBE)]
    assert (obj.scale.x, obj.scale.y, obj.scale.z) == pytest.approx((0.02, 0.02, 0.02))
    assert obj.pose.position.z == pytest.approx(0.015)
    region = by_ns[('caged_region', Marker.CUBE_LIST)]
    assert region.points and region.scale.x == pytest.approx(0.002) and region.color.a < 1.0
    assert all(m.header.frame_id == 'hand_base' for m in markers.markers)

    # a late subscriber gets the latest verdict at once (transient local)
    late = Recorder(helper, CageVerdict, f'/{c.name}/verdict', LATEST_STATE_QOS)
    try:
        got = late.wait_for(lambda ms: ms, 5, 'the latched verdict on a late subscription')
        assert got[-1].verdict == CAGED
    finally:
        helper.destroy_subscription(late.sub)

    # opening: ESCAPES, one component, no caged region any more
    v = c.verdict_for(c.publish(OPEN))
    assert v.verdict == ESCAPES and v.free_components == 1 and v.caged_volume == 0
    assert (
        v.orientation_samples > 0 and v.voxel_size == pytest.approx(0.002) and v.compute_time > 0
    )
    c.components.wait_for(lambda ms: ms and ms[-1].data == 1, 5, 'free_components 1')
    last = c.markers.wait_for(
        lambda ms: ms and not any(m.ns == 'caged_region' for m in ms[-1].markers) and ms[-1], 5,
        'markers without a caged region')
    assert any(m.ns == 'object' for m in last.markers)

    diag = Recorder(helper, DiagnosticArray, '/diagnostics', 10)
    try:
        arr = diag.wait_for(lambda ms: [m for m in ms if any(c.name in s.name for s in m.status)],
                            5, '/diagnostics from the node')[-1]
    finally:
        helper.destroy_subscription(diag.sub)
    status = next(s for s in arr.status if c.name in s.name)
    values = {kv.key: kv.value for kv in status.values}
    for key in ('state_age', 'compute_time', 'verdict_latency', 'last_error', 'verdict',
                'joint_states_accepted', 'computations'):
        assert key in values, f'diagnostics lack {key}: {sorted(values)}'
    assert float(values['state_age']) >= 0 and float(values['compute_time']) > 0
    assert values['last_error'] == ''


def test_object_pose_moves_the_object_and_bad_poses_are_refused(closed_cage):
    from geometry_msgs.msg import PoseStamped

    c = closed_cage
    pose = PoseStamped()
    pose.header.frame_id = 'hand_base'
    pose.pose.position.z = 0.06  # above the fingertips
    pose.pose.orientation.w = 1.0
    n0 = c.node.stats().computations
    c.pose_pub.publish(pose)
    v = c.verdicts.wait_for(lambda ms: ms[-1].verdict == ESCAPES and ms[-1], 10,
                            'ESCAPES once the object is above the fingers')
    assert c.node.stats().computations == n0 + 1 and v.free_components == 2
    refused = c.node.stats().object_poses_refused
    wrong = PoseStamped()
    wrong.header.frame_id = 'world'
    wrong.pose.orientation.w = 1.0
    c.pose_pub.publish(wrong)
    nan = PoseStamped()
    nan.pose.position.x = math.nan
    nan.pose.orientation.w = 1.0
    c.pose_pub.publish(nan)
    zero_q = PoseStamped()
    zero_q.pose.orientation.w = 0.0
    c.pose_pub.publish(zero_q)
    c.wait_stats(lambda s: s.object_poses_refused == refused + 3, 5,
                 'three bad poses to be refused')
    back = PoseStamped()
    back.pose.position.z = 0.015
    back.pose.orientation.w = 1.0
    c.pose_pub.publish(back)
    c.verdicts.wait_for(lambda ms: ms[-1].verdict == CAGED, 10,
                        'CAGED again with the object back inside')


# ---------------------------------------------------------------------------- the service


def test_service_latest_state_and_what_if(closed_cage):
    c = closed_cage
    stamp = stamp_to_ns(c.verdicts.snapshot()[-1].header.stamp)
    r = c.call(c.request())
    assert r.success and r.message == '', r.message
    assert r.verdict.verdict == CAGED and r.verdict.free_components == 2
    assert (
        stamp_to_ns(r.verdict.header.stamp) == stamp and r.verdict.header.frame_id == 'hand_base'
    )
    r = c.call(c.request(joints=OPEN))
    assert r.success and r.verdict.verdict == ESCAPES, r.message
    # a what-if posture does not change the monitored state
    assert c.node.joint_positions() == pytest.approx(CLOSED)
    # partial what-if: the other joints keep their latest values (here: closed)
    r = c.call(c.request(joints={j: HALF[j] for j in PAPER_JOINTS if j.startswith('finger0_')}))
    assert r.success and r.verdict.verdict in (CAGED, ESCAPES, CageVerdict.UNCERTAIN)
    # the object in the request: a small sphere slips out of the closed hand
    req = c.request()
    req.object.type = 2
    req.object.dimensions = [0.003]
    r = c.call(req)
    assert r.success and r.verdict.verdict == ESCAPES, r.verdict.detail
    # grid overrides and the certified test
    r = c.call(c.request(orientation_samples=72, voxel_size=0.003))
    assert r.success and r.verdict.voxel_size == pytest.approx(0.003)
    r = c.call(c.request(nominal=False))
    assert r.success and r.verdict.verdict == CAGED and r.verdict.certified, r.verdict.detail


def test_service_refuses_without_a_joint_state(cage):
    r = cage.call(cage.request())
    assert not r.success and 'no joint state received yet' in r.message
    assert r.verdict.verdict == UNKNOWN
    # a complete what-if posture needs no joint state
    r = cage.call(cage.request(joints=CLOSED))
    assert r.success and r.verdict.verdict == CAGED, r.message


def _refusals():
    def req(c, **kw):
        return c.request(**kw)

    def with_pose(c, x=0.0, y=0.0, z=0.015, q=(0.0, 0.0, 0.0, 1.0), frame=''):
        r = c.request(z=z)
        r.object_pose.header.frame_id = frame
        r.object_pose.pose.position.x, r.object_pose.pose.position.y = x, y
        o = r.object_pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        return r

    def with_joints(c, names, positions):
        r = c.request()
        r.joint_state.name = names
        r.joint_state.position = positions
        return r

    def with_object(c, type_, dims):
        r = c.request()
        r.object.type = type_
        r.object.dimensions = dims
        return r

    j0 = PAPER_JOINTS[0]
    return {
        'nan_joint': (lambda c: with_joints(c, [j0], [math.nan]),
                      r'joint_state: positions must be finite.*finger0_joint1=nan'),
        'unknown_joint': (lambda c: with_joints(c, ['thumb_joint', j0], [0.1, 0.2]),
                          r"unknown joint name\(s\) 'thumb_joint'"),
        'mismatched_lengths': (lambda c: with_joints(c, [j0, PAPER_JOINTS[1]], [0.1]),
                               r'2 names but 1 positions'),
        'positions_without_names': (lambda c: with_joints(c, [], [0.1]),
                                    r'1 positions but no names'),
        'outside_limits': (lambda c: with_joints(c, [j0], [3.0]),
                           r'outside the joint limits.*finger0_joint1=3'),
        'non_unit_quaternion': (lambda c: with_pose(c, q=(0.0, 0.0, 0.0, 2.0)),
                                r'not unit length \(norm 2\)'),
        'zero_quaternion': (lambda c: with_pose(c, q=(0.0, 0.0, 0.0, 0.0)),
                            r'not unit length \(norm 0\)'),
        'nan_quaternion': (lambda c: with_pose(c, q=(math.nan, 0.0, 0.0, 1.0)),
                           r'orientation must be 4 finite numbers'),
        'nan_position': (lambda c: with_pose(c, x=math.nan), r'position must be 3 finite numbers'),
        'wrong_frame': (lambda c: with_pose(c, frame='world'),
                        r"frame_id is 'world'.*base frame 'hand_base'"),
        'outside_box': (lambda c: with_pose(c, x=1.0), r'outside the position box'),
        'memory': (lambda c: req(c, voxel_size=0.0001),
                   r'needs about [\d.]+ GiB.*more than the budget'),
        'orientations': (lambda c: req(c, orientation_samples=100),
                         r'orientation_samples must be 0 .* 72, 576, 4608, 36864; got 100'),
        'negative_voxel': (lambda c: req(c, voxel_size=-0.001),
                           r'voxel_size must be 0 .* got -0.001'),
        'nan_voxel': (lambda c: req(c, voxel_size=math.nan), r'voxel_size must be 0'),
        'prism': (lambda c: with_object(c, 5, [0.01]),
                  r'object: unsupported SolidPrimitive type 5'),
        'unknown_type': (lambda c: with_object(c, 42, [0.01]),
                         r'unsupported SolidPrimitive type 42'),
        'negative_dims': (lambda c: with_object(c, 1, [0.02, -0.02, 0.02]),
                          r'box: dimensions must be finite and > 0'),
        'wrong_dim_count': (lambda c: with_object(c, 2, [0.01, 0.02]),
                            r'sphere: expected 1 dimension'),
    }


REFUSALS = _refusals()


def test_service_refusals(closed_cage):
    """Every request the node cannot answer: success=false, a precise message, UNKNOWN."""
    c = closed_cage
    failures = []
    for name, (make, pattern) in REFUSALS.items():
        r = c.call(make(c), timeout=30)
        if r.success or not re.search(pattern, r.message) or r.verdict.verdict != UNKNOWN:
            failures.append(f'{name}: success={r.success} message={r.message!r}')
    assert not failures, '\n'.join(failures)
    # the node is unharmed
    r = c.call(c.request())
    assert r.success and r.verdict.verdict == CAGED
    assert c.node.stats().queries_refused >= len(REFUSALS)


def test_service_concurrent_clients(closed_cage, helper):
    from cage_ros_interfaces.srv import CheckCage

    c = closed_cage
    clients = [helper.create_client(CheckCage, f'/{c.name}/check_cage') for _ in range(4)]
    try:
        for cl in clients:
            assert cl.wait_for_service(timeout_sec=5)
        postures = [OPEN, CLOSED, HALF, OPEN]
        futures = [cl.call_async(c.request(joints=p)) for cl, p in zip(clients, postures)]
        wait_until(lambda: all(f.done() for f in futures), 60,
                   'all four concurrent calls to be answered')
        verdicts = [f.result().verdict.verdict for f in futures]
        assert all(f.result().success for f in futures)
        assert (
            verdicts[0] == verdicts[3] == ESCAPES
            and verdicts[1] == CAGED
            and verdicts[2] == ESCAPES
        )
    finally:
        for cl in clients:
            helper.destroy_client(cl)


def test_service_refuses_when_busy(make_cage):
    c = make_cage(max_queued_queries=1, max_concurrent_queries=1)
    slow = c.client.call_async(c.request(joints=CLOSED, orientation_samples=4608))
    c.wait_stats(lambda s: s.queries_in_flight == 1, 10, 'the slow query to start')
    r = c.call(c.request(joints=OPEN), timeout=10)
    assert not r.success and r.message.startswith('busy'), r.message
    wait_until(slow.done, 120, 'the slow query to finish')
    assert slow.result().success and slow.result().verdict.verdict == CAGED


# ---------------------------------------------------------------------------- parameters


@pytest.mark.parametrize('name, value, reason', [
    ('voxel_size', -1.0, r'voxel_size'),
    ('voxel_size', 1e-4, r'needs about .* more than memory_budget'),
    ('orientation_samples', 100,
     r'orientation_samples must be one of 72, 576, 4608, 36864, got 100'),
    ('hand', 'no_such_hand', r"hand: no built-in hand or URDF file named 'no_such_hand'"),
    ('hand', "<robot name='x'><link", r'hand: '),
    ('object_type', 'torus', r'object_type must be one of'),
    ('object_dimensions', [0.02], r'box: expected 3 dimension'),
    ('object_dimensions', [1, 1, 1], r'Wrong parameter type'),
    ('object_type', 'mesh', r'object_mesh \(the file\) is empty'),
    ('object_orientation', [0.0, 0.0, 0.0, 0.0], r'not unit length'),
    ('object_position', [0.0, 0.0], r'object_position must be 3 finite numbers'),
    ('mode', 'fast', r'mode must be one of nominal, certified'),
    ('max_queued_queries', 3, r'read-only'),
])
def test_bad_parameters_are_refused_and_the_old_value_kept(cage, name, value, reason):
    old = cage.node.get_parameter(name).value
    result = cage.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and re.search(reason, result.reason), result.reason
    assert cage.node.get_parameter(name).value == old
    assert cage.node.config.values[name] == old


def test_verdict_latency_is_measured_from_the_input_that_caused_it(closed_cage):
    """
    Issue 15.

    After a parameter change (or an object pose) the verdict's latency on /diagnostics is the time
    from that change to the verdict — never the age of the joint state (which here is older than
    the whole exchange).
    """
    import time

    from geometry_msgs.msg import PoseStamped
    from node_harness import diagnostics_values

    c = closed_cage
    time.sleep(1.5)  # the joint state is now at least this old

    def exchange(start, wait):
        t0 = time.monotonic()
        n = c.node.stats().computations
        start()
        wait()
        c.wait_stats(lambda s: s.computations > n, 10, "the computation's figures")
        elapsed = time.monotonic() - t0
        d = diagnostics_values(c.node)
        assert float(d['state_age']) >= 1.5
        assert 0 <= float(d['verdict_latency']) <= elapsed, (d['verdict_latency'], elapsed,
                                                             d['state_age'])

    exchange(lambda: c.node.set_parameters([Parameter('voxel_size', value=0.003)]),
             lambda: c.verdicts.wait_for(lambda ms: ms[-1].voxel_size == pytest.approx(0.003), 10,
                                         'a verdict at the new voxel size'))
    time.sleep(0.5)
    pose = PoseStamped()
    pose.header.frame_id = 'hand_base'
    pose.pose.position.z = 0.06  # above the fingertips
    pose.pose.orientation.w = 1.0
    exchange(lambda: c.pose_pub.publish(pose),
             lambda: c.verdicts.wait_for(lambda ms: ms[-1].verdict == ESCAPES, 10,
                                         'ESCAPES above the hand'))


def test_good_parameter_change_recomputes(closed_cage):
    c = closed_cage
    result = c.node.set_parameters([Parameter('voxel_size', value=0.003)])[0]
    assert result.successful, result.reason
    v = c.verdicts.wait_for(lambda ms: ms[-1].voxel_size == pytest.approx(0.003) and ms[-1], 10,
                            'a verdict at the new voxel size')
    assert v.verdict == CAGED
    result = c.node.set_parameters([Parameter('object_dimensions',
                                              value=[0.003, 0.003, 0.003])])[0]
    assert result.successful, result.reason
    c.verdicts.wait_for(lambda ms: ms[-1].verdict == ESCAPES, 10, 'ESCAPES for a 3 mm cube')
