"""
cage_node under bad input and faults.

Every entry point refuses what it cannot use with a reason and keeps its state; a computation that
raises (any exception) is reported and the node keeps serving; a client that disappears mid-call
wedges nothing; SIGINT and SIGTERM end the process within a second, even mid-computation.

In-process like test_node.py (one rclpy context spinning in a thread, a fresh node per test,
the 2 mm grid), except the signal test, which starts ``cage_node`` as its own process.
"""

from __future__ import annotations

import itertools
import math
import re
import signal
import subprocess
import sys
import textwrap
import time

from node_harness import (  # noqa: F401 (watchdog: an autouse fixture)
    Cage,
    CLOSED,
    diagnostics_values,
    graph,
    joint_state,
    kill_process_group,
    node_command,
    OPEN,
    PAPER_JOINTS,
    Recorder,
    reliable,
    start_process,
    wait_until,
    watchdog,
)
import pytest

pytest.importorskip('rclpy')
import cage_ros.monitor.core as monitor_core  # noqa: E402, I100
from cage_ros.monitor.intake import MAX_JOINT_NAMES  # noqa: E402
import cage_ros.ros.node as node_module  # noqa: E402
from cage_ros.ros.node import LATEST_STATE_QOS  # noqa: E402
from cage_ros.ros.ros_convert import stamp_to_ns  # noqa: E402
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402
from cage_ros_interfaces.srv import CheckCage  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

# Absurd inputs (1e308 m, say) make numpy warn of overflow inside the engine before the
# node refuses them; the refusal is what is tested here.
pytestmark = [pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning'),
              pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')]

CAGED, ESCAPES, UNKNOWN = CageVerdict.CAGED, CageVerdict.ESCAPES, CageVerdict.UNKNOWN
S = 1_000_000_000  # ns
_ids = itertools.count()


@pytest.fixture
def closed_cage(make_cage) -> Cage:
    c = make_cage()
    v = c.verdict_for(c.publish(CLOSED))
    assert v.verdict == CAGED, v.detail
    return c


# ============================================================================ joint_states


def _msg(positions=None, names=None, values=None, velocity=0, effort=0, sec=None, nanosec=None):
    msg = joint_state(positions or {})
    if names is not None:
        msg.name = names
    if values is not None:
        msg.position = values
    msg.velocity = [0.0] * velocity
    msg.effort = [0.0] * effort
    if sec is not None:
        msg.header.stamp.sec = sec
    if nanosec is not None:
        msg.header.stamp.nanosec = nanosec
    return msg


J0 = PAPER_JOINTS[0]
BAD_JOINT_STATES = {
    'nan': (lambda: _msg({**OPEN, J0: math.nan}), r'non-finite position\(s\) finger0_joint1=nan'),
    'inf': (lambda: _msg({**OPEN, PAPER_JOINTS[7]: -math.inf}),
            r'non-finite .*finger1_joint4=-inf'),
    'short_position': (lambda: _msg(OPEN, values=[0.0] * 31), r'32 joint names but 31 positions'),
    'velocity_length': (lambda: _msg(OPEN, velocity=3), r'32 joint names but 3 velocity values'),
    'effort_length': (lambda: _msg(OPEN, effort=33), r'32 joint names but 33 effort values'),
    'no_names': (lambda: _msg({}), r'no joint names \(0 positions\)'),
    'positions_only': (lambda: _msg({}, values=[0.1, 0.2]), r'no joint names \(2 positions\)'),
    'empty_name': (lambda: _msg(OPEN, names=list(PAPER_JOINTS[:31]) + ['']),
                   r'joint name #31 is empty'),
    'duplicate': (lambda: _msg(OPEN, names=list(PAPER_JOINTS[:31]) + [J0]),
                  r"duplicate joint name\(s\) 'finger0_joint1'"),
    'huge': (lambda: _msg(names=[f'j{i}' for i in range(100_000)], values=[0.0] * 100_000),
             rf'100000 joint names \(more than {MAX_JOINT_NAMES}\)'),
    'negative_stamp': (lambda: _msg(OPEN, sec=-5),
                       r'header.stamp \(sec=-5, nanosec=0\) is not a valid time'),
    'bad_nanosec': (lambda: _msg(OPEN, sec=3, nanosec=1_000_000_000),
                    r'nanosec=1000000000\) is not a valid time'),
}


def test_bad_joint_states_over_the_topic_are_refused_and_the_state_kept(closed_cage):
    """
    Each bad message, sent on joint_states.

    Refused (counted, with its reason on /diagnostics), the state and the verdict unchanged; then a
    good message is computed.
    """
    c = closed_cage
    before = c.node.joint_positions()
    verdicts = len(c.verdicts.snapshot())
    failures = []
    for name, (make, pattern) in BAD_JOINT_STATES.items():
        refused = c.node.stats().joint_states_refused
        t0 = time.monotonic()
        c.publish_raw(make())
        c.wait_stats(lambda s: s.joint_states_refused == refused + 1, 10,
                     f'the {name} message to be refused')
        reason = diagnostics_values(c.node)['last_refusal']
        if not re.search(pattern, reason) or len(reason) > 1000:
            failures.append(f'{name}: {reason[:300]!r}')
        if name == 'huge':
            took = time.monotonic() - t0
            print(f'\n100 000-name joint state refused {took:.3f} s after it was published')
    assert not failures, '\n'.join(failures)
    assert c.node.joint_positions() == before, 'a refused message changed the state'
    assert len(c.verdicts.snapshot()) == verdicts, 'a refused message produced a verdict'
    assert c.node.stats().internal_errors == 0
    v = c.verdict_for(c.publish(OPEN))
    assert v.verdict == ESCAPES, v.detail


def test_other_robots_joints_are_ignored_and_limits_clamped(make_cage):
    c = make_cage()
    # a message with none of the hand's joints: ignored (not refused), nothing changes
    c.publish({}, extra={'arm_shoulder': 0.3, 'arm_elbow': math.nan})
    c.wait_stats(lambda s: s.joint_states_ignored == 1, 10, "the arm's message to be ignored")
    assert c.node.joint_positions() == {} and c.node.stats().joint_states_refused == 0
    # just out of the URDF limits (+-pi/2), within joint_limit_tolerance (0.05 rad): encoder
    # noise, clamped, counted, and the verdict is computed
    over = {**CLOSED, J0: math.pi / 2 + 0.03, PAPER_JOINTS[1]: -math.pi / 2 - 0.049}
    v = c.verdict_for(c.publish(over))
    assert v.verdict in (CAGED, ESCAPES, CageVerdict.UNCERTAIN), v.detail
    got = c.node.joint_positions()
    assert got[J0] == pytest.approx(math.pi / 2) and got[PAPER_JOINTS[1]] == pytest.approx(
        -math.pi / 2
    )
    assert c.node.stats().joint_states_clamped == 1
    assert diagnostics_values(c.node)['joint_states_clamped'] == '1'


def test_readings_far_outside_the_limits_are_refused_not_clamped(closed_cage):
    """
    Issue 15.

    1e300 (or 0.06 rad past a limit, beyond joint_limit_tolerance) is not a posture: clamping it
    would close the hand and change the verdict. The message is refused as a whole, counted on
    /diagnostics, the state and the verdict kept; a larger tolerance set at run time clamps the
    0.06 rad reading again.
    """
    c = closed_cage
    before = c.node.joint_positions()
    n_verdicts = len(c.verdicts.snapshot())
    for k, bad in enumerate(({**OPEN, J0: 1e300}, {**OPEN, PAPER_JOINTS[5]: -math.pi / 2 - 0.06})):
        c.publish(bad)
        c.wait_stats(lambda s, k=k: s.joint_states_out_of_limits == k + 1, 10,
                     f'bad reading {k} refused')
        d = diagnostics_values(c.node)
        assert d['joint_states_out_of_limits'] == str(k + 1)
        assert d['joint_states_refused'] == str(k + 1)
        assert re.search(r'far outside the URDF limits '
                         r'.*(finger0_joint1=1e\+300|finger1_joint2=-1.6308)',
                         d['last_refusal']), \
            d['last_refusal']
    assert c.node.joint_positions() == before, 'a refused message changed the state'
    time.sleep(0.3)
    assert len(c.verdicts.snapshot()) == n_verdicts, 'a refused message produced a verdict'
    assert c.verdicts.snapshot()[-1].verdict == CAGED
    assert c.node.stats().joint_states_clamped == 0

    res = c.node.set_parameters([Parameter('joint_limit_tolerance', value=0.1)])[0]
    assert res.successful, res.reason
    v = c.verdict_for(c.publish({**OPEN, PAPER_JOINTS[5]: -math.pi / 2 - 0.06}))
    assert v.verdict == ESCAPES, v.detail
    assert c.node.joint_positions()[PAPER_JOINTS[5]] == pytest.approx(-math.pi / 2)
    assert c.node.stats().joint_states_clamped == 1
    assert c.node.stats().joint_states_out_of_limits == 2


def test_stamp_policy(make_cage):
    """
    Late messages (older than the newest stamp of the same joints by up to 1 s) are refused.

    Larger steps back are clock resets and are accepted; order is per joint; stamps ahead of the
    node's clock are accepted with a warning; invalid times are refused.
    """
    c = make_cage()
    n = c.node

    def send(positions, stamp_ns):
        return n.take_joint_state(joint_state(positions, stamp_ns))

    t = 50 * S
    assert send(CLOSED, t) == ('accepted', '')
    assert send(CLOSED, t)[0] == 'accepted', 'an equal stamp is not late'
    out, why = send(OPEN, t - 300_000_000)
    assert out == 'refused' and '0.300 s older' in why and 'out-of-order' in why, why
    out, why = send(OPEN, t - S)
    assert out == 'refused', 'exactly the window back is still late'
    assert n.joint_positions() == CLOSED and n.latest_stamp_ns() == t, 'the newer state is kept'
    assert n.stats().joint_states_late == 2
    # a step back of more than 1 s: a bag replayed in a loop, a simulation reset
    out, why = send(OPEN, t - 5 * S)
    assert out == 'accepted' and 'jumped back by 5.000 s' in why and 'clock reset' in why, why
    assert n.joint_positions() == OPEN and n.stats().stamp_resets == 1
    # order is kept per joint: a second publisher whose clock lags by 0.5 s, covering other
    # joints, is not late ...
    a, b = PAPER_JOINTS[:16], PAPER_JOINTS[16:]
    t2 = t - 4 * S
    assert send({j: CLOSED[j] for j in a}, t2)[0] == 'accepted'
    assert send({j: CLOSED[j] for j in b}, t2 - S // 2)[0] == 'accepted'
    assert n.joint_positions() == CLOSED
    # ... but the same joints, 0.5 s older, are
    assert send({j: OPEN[j] for j in a}, t2 - S // 2)[0] == 'refused'
    # ahead of the node's clock (wall time here): accepted, with a warning
    now = n.get_clock().now().nanoseconds
    out, why = send(OPEN, now + 10 * S)
    assert out == 'accepted' and re.search(r"\d+\.\d{3} s ahead of the node's clock", why), why
    assert n.stats().stamps_in_future == 1
    # invalid times
    for sec, nanosec in ((-1, 0), (1, 2_000_000_000)):
        msg = joint_state(CLOSED)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        out, why = n.take_joint_state(msg)
        assert out == 'refused' and 'is not a valid time' in why
    values = diagnostics_values(n)
    assert values['joint_states_late'] == '3' and values['stamp_resets'] == '1'
    assert values['stamps_in_future'] == '1'


def test_zero_stamp_means_now_and_the_verdict_carries_the_newest_stamp(make_cage):
    c = make_cage()
    c.publish(CLOSED, stamp_ns=0)
    v = c.verdicts.wait_for(lambda ms: [m for m in ms if m.verdict == CAGED], 30, 'CAGED')[-1]
    assert abs(stamp_to_ns(v.header.stamp) * 1e-9 - time.time()) < 30, (
        'a zero stamp is the receive time'
    )
    # a late message is not computed and does not move the verdict's stamp back
    newest = c.node.latest_stamp_ns()
    c.publish(OPEN, stamp_ns=newest - S // 10)
    c.wait_stats(lambda s: s.joint_states_late == 1, 10, 'the late message to be refused')
    time.sleep(0.3)  # a quiet period: no verdict may come of it
    assert c.verdicts.snapshot()[-1].verdict == CAGED
    assert stamp_to_ns(c.verdicts.snapshot()[-1].header.stamp) == newest


def test_huge_message_does_not_stall_the_node(closed_cage):
    """A million names: refused, and the next good state is computed as quickly as ever."""
    c = closed_cage
    big = _msg(names=[f'j{i}' for i in range(1_000_000)], values=[0.0] * 1_000_000)
    refused = c.node.stats().joint_states_refused
    t0 = time.monotonic()
    c.publish_raw(big)
    c.wait_stats(lambda s: s.joint_states_refused == refused + 1, 20,
                 'the huge message to be refused')
    t_refused = time.monotonic() - t0
    v = c.verdict_for(c.publish(OPEN), timeout=20)
    assert v.verdict == ESCAPES
    print(f'\n1 000 000-name joint state refused {t_refused:.2f} s after publishing; '
          f'next verdict {time.monotonic() - t0:.2f} s after it')


# ============================================================================ object poses


def test_object_pose_edges(closed_cage):
    from geometry_msgs.msg import PoseStamped

    c = closed_cage
    good = c.node.object_pose()
    cases = {
        'long_frame': ('x' * 100_000, (0, 0, 0.015), (0, 0, 0, 1),
                       r"frame_id is 'xxxx.*…' \(100000 characters\)"),
        'huge_position': ('', (1e308, 0, 0), (0, 0, 0, 1),
                          None),  # finite: accepted, then outside the box
        'inf_position': ('', (math.inf, 0, 0), (0, 0, 0, 1), r'position must be 3 finite numbers'),
        'zero_quaternion': ('', (0, 0, 0.015), (0, 0, 0, 0), r'not unit length \(norm 0\)'),
        'long_quaternion': ('', (0, 0, 0.015), (0, 0, 0, 1.01), r'not unit length \(norm 1.01\)'),
        'huge_quaternion': ('', (0, 0, 0.015), (1e308, 1e308, 0, 0), r'not unit length'),
    }
    for name, (frame, p, q, pattern) in cases.items():
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        out, why = c.node.take_object_pose(msg)
        if pattern is None:
            assert out == 'accepted', (name, why)
        else:
            assert out == 'refused' and re.search(pattern,
                                                  why) and len(why) < 1000, (name, why[:300])
    # the accepted far-away pose: an UNKNOWN verdict that says why, and the node carries on
    v = c.verdicts.wait_for(lambda ms: ms[-1].verdict == UNKNOWN and ms[-1], 20,
                            'UNKNOWN for the far pose')
    assert 'outside the position box' in v.detail
    back = PoseStamped()
    back.pose.position.z = float(good[0][2])
    back.pose.orientation.w = 1.0
    assert c.node.take_object_pose(back)[0] == 'accepted'
    c.verdicts.wait_for(lambda ms: ms[-1].verdict == CAGED, 20, 'CAGED with the object back')


# ============================================================================ the service


def _req(c, **fields):
    return c.request(**fields)


def _obj(c, kind, dims):
    r = c.request()
    r.object.type = kind
    r.object.dimensions = [float(d) for d in dims]
    return r


def _pose(c, p=(0.0, 0.0, 0.015), q=(0.0, 0.0, 0.0, 1.0), frame=''):
    r = c.request(z=p[2])
    r.object_pose.header.frame_id = frame
    r.object_pose.pose.position.x, r.object_pose.pose.position.y = p[0], p[1]
    o = r.object_pose.pose.orientation
    o.x, o.y, o.z, o.w = q
    return r


def _what_if(c, names, values, velocity=0):
    r = c.request()
    r.joint_state.name = names
    r.joint_state.position = values
    r.joint_state.velocity = [0.0] * velocity
    return r


SERVICE_EDGES = {
    # (request, pattern of the refusal; None: answered)
    'zero_dimension': (lambda c: _obj(c, 1, [0.02, 0.0, 0.02]),
                       r'box: dimensions must be finite and > 0'),
    'negative_radius': (lambda c: _obj(c, 2, [-0.01]),
                        r'sphere: dimensions must be finite and > 0'),
    'nan_height': (lambda c: _obj(c, 3, [math.nan, 0.01]), r'cylinder: dimensions must be finite'),
    'no_dimensions': (lambda c: _obj(c, 4, []), r'cone: expected 2 dimension\(s\), got 0'),
    'eleven_metres': (lambda c: _obj(c, 1, [11, 0.02, 0.02]), r'larger than 10 m'),
    'prism': (lambda c: _obj(c, 5, [0.01]), r'unsupported SolidPrimitive type 5 \(prism\)'),
    'type_255': (lambda c: _obj(c, 255, [0.01]), r'unsupported SolidPrimitive type 255'),
    'tiny_sphere': (lambda c: _obj(c, 2, [1e-300]), None),  # a point: it escapes
    'zero_quaternion': (lambda c: _pose(c, q=(0.0, 0.0, 0.0, 0.0)), r'not unit length \(norm 0\)'),
    'half_quaternion': (lambda c: _pose(c, q=(0.0, 0.0, 0.0, 0.5)),
                        r'not unit length \(norm 0.5\)'),
    'almost_unit': (lambda c: _pose(c, q=(0.0, 0.0, 0.0, 1.0005)),
                    None),  # within 1e-3: normalised
    'outside_box': (lambda c: _pose(c, p=(0.0, 0.0, 0.5)),
                    r'object position \[0.0, 0.0, 0.5\] m is outside the position box'),
    'far_outside_box': (lambda c: _pose(c, p=(1e300, 0.0, 0.0)), r'outside the position box'),
    'long_frame': (lambda c: _pose(c, frame='f' * 10_000),
                   r"frame_id is 'ffff.*…' \(10000 characters\)"),
    'orientations_1': (lambda c: _req(c, orientation_samples=1),
                       r'orientation_samples must be 0 .*; got 1$'),
    'orientations_73': (lambda c: _req(c, orientation_samples=73), r'got 73$'),
    'orientations_max': (lambda c: _req(c, orientation_samples=2**32 - 1), r'got 4294967295$'),
    'orientations_72': (lambda c: _req(c, orientation_samples=72), None),
    'voxel_denormal': (lambda c: _req(c, voxel_size=5e-324),
                       r'voxel_size must be 0 .* from 1e-05 to 1 in metres; got 5e-324'),
    'voxel_1e-300': (lambda c: _req(c, voxel_size=1e-300),
                     r'from 1e-05 to 1 in metres; got 1e-300'),
    'voxel_inf': (lambda c: _req(c, voxel_size=math.inf), r'got inf'),
    'voxel_huge': (lambda c: _req(c, voxel_size=1e300), r'got 1e\+300'),
    'voxel_memory': (lambda c: _req(c, voxel_size=1e-5),
                     r'this grid needs about 6.8 TiB \(\d+x\d+x\d+ voxels x 20 orientations\), '
                     r'more than the budget of 4.0 GiB'),
    'voxel_coarse': (lambda c: _req(c, voxel_size=0.5),
                     r'box_size 0.1 m holds fewer than 3 voxels of 0.5 m'),
    'what_if_velocity': (lambda c: _what_if(c, [J0], [0.1], velocity=2),
                         r'1 joint names but 2 velocity values'),
    'what_if_empty_name': (lambda c: _what_if(c, [J0, ''], [0.1, 0.1]), r'joint name #1 is empty'),
    'what_if_huge': (lambda c: _what_if(c, [f'j{i}' for i in range(20_000)], [0.0] * 20_000),
                     rf'20000 joint names \(more than {MAX_JOINT_NAMES}\)'),
    'what_if_many_unknown': (lambda c: _what_if(c, [f'j{i}' for i in range(5000)] + ['j1'],
                                                [0.0] * 5001),
                             r"duplicate joint name\(s\) 'j1'"),
    'what_if_unknown_list': (lambda c: _what_if(c, [f'j{i}' for i in range(5000)], [0.0] * 5000),
                             r"unknown joint name\(s\) 'j0', 'j1', .*… \(5000 in all\)"),
}


def test_service_edge_values(closed_cage):
    """Every field at its edges: refused with the reason (never an internal error), or answered."""
    c = closed_cage
    failures = []
    for name, (make, pattern) in SERVICE_EDGES.items():
        t0 = time.monotonic()
        r = c.call(make(c), timeout=30)
        took = time.monotonic() - t0
        if pattern is None:
            if not r.success:
                failures.append(f'{name}: refused: {r.message!r}')
        elif r.success or not re.search(pattern, r.message) or r.verdict.verdict != UNKNOWN \
                or 'internal error' in r.message or len(r.message) > 1000:
            failures.append(f'{name}: success={r.success} message={r.message[:300]!r}')
        if took > 10:
            failures.append(f'{name}: took {took:.1f} s')
    assert not failures, '\n'.join(failures)
    assert c.node.stats().internal_errors == 0
    r = c.call(c.request())
    assert r.success and r.verdict.verdict == CAGED


@pytest.mark.parametrize('name, value, reason', [
    ('voxel_size', math.nan, r'out of range'),
    ('box_size', 0.004, r'box_size 0.004 m holds fewer than 3 voxels of 0.002 m'),
    ('base_frame', 'hand\x01base',
     r'base_frame must not contain white space or control characters'),
    ('memory_budget', 2**50, r'out of range'),
    ('time_budget', 0.0, r'out of range'),
    ('object_dimensions', [0.02, math.inf, 0.02], r'dimensions must be finite and > 0'),
    ('object_position', [0.0, 0.0, math.nan], r'object_position must be 3 finite numbers'),
    ('hand', "<robot name='r'><link name='a'/></robot>", r'hand: .*no actuated joints|hand: '),
])
def test_more_bad_parameters_keep_the_old_configuration(closed_cage, name, value, reason):
    c = closed_cage
    cfg = c.node.config
    result = c.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and re.search(reason, result.reason), result.reason
    assert c.node.config is cfg, 'a refused change must keep the configuration object itself'
    # and the node still computes
    v = c.verdict_for(c.publish(OPEN))
    assert v.verdict == ESCAPES


# ============================================================================ faults


class FaultyEngine:
    """Stands in for the engine's check_cage: raises ``error`` while it is set."""

    def __init__(self, real):
        self.real = real
        self.error: BaseException | None = None
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.error is not None:
            raise self.error
        return self.real(*args, **kwargs)


@pytest.fixture
def faulty(monkeypatch):
    engine = FaultyEngine(monitor_core.check_cage)
    monkeypatch.setattr(monitor_core, 'check_cage', engine)
    return engine


@pytest.mark.parametrize('error', [RuntimeError('boom'), IndexError('index 7 is out of bounds'),
                                   KeyError('finger9'), SystemExit(3)],
                         ids=['RuntimeError', 'IndexError', 'KeyError', 'SystemExit'])
def test_monitor_survives_any_exception(make_cage, faulty, error):
    """
    A computation that raises.

    UNKNOWN with the reason, ERROR on /diagnostics, the worker alive; the next state — even the
    same posture again — gets a real verdict.
    """
    c = make_cage()
    faulty.error = error
    v = c.verdict_for(c.publish(CLOSED))
    assert v.verdict == UNKNOWN and 'internal error in the monitor' in v.detail, v.detail
    assert type(error).__name__ in v.detail
    status = c.node.diagnostics().status[0]
    assert status.level == DiagnosticStatus.ERROR and type(error).__name__ in status.message
    values = diagnostics_values(c.node)
    assert values['internal_errors'] == '1' and values['computations_failed'] == '1'
    assert c.node.monitor.worker.is_alive(), 'the monitor worker died'
    faulty.error = None
    v = c.verdict_for(c.publish(CLOSED))  # the very same posture: computed again
    assert v.verdict == CAGED, v.detail
    assert c.node.diagnostics().status[0].level == DiagnosticStatus.OK
    v = c.verdict_for(c.publish(OPEN))
    assert v.verdict == ESCAPES


def test_service_survives_any_exception(closed_cage, faulty):
    c = closed_cage
    for error in (RuntimeError('boom'), IndexError('list index out of range'), SystemExit(1)):
        faulty.error = error
        r = c.call(c.request(joints=OPEN))
        assert not r.success and r.message.startswith('internal error: '
                                                      f'{type(error).__name__}'), r.message
        assert r.verdict.verdict == UNKNOWN
    faulty.error = None
    r = c.call(c.request(joints=OPEN))
    assert r.success and r.verdict.verdict == ESCAPES
    assert c.node.stats().queries_in_flight == 0 and c.node.stats().internal_errors == 3


def test_a_failing_marker_build_keeps_the_verdict(make_cage, monkeypatch):
    def broken(*_a, **_k):
        raise ValueError('QhullError: initial simplex is flat')

    c = make_cage()
    monkeypatch.setattr(node_module, 'build_markers', broken)
    v = c.verdict_for(c.publish(CLOSED))
    assert v.verdict == CAGED, 'markers are a picture of the verdict, not the verdict'
    c.wait_stats(lambda s: s.markers_failed == 1, 5, 'the marker failure to be counted')
    time.sleep(0.2)
    assert c.verdicts.snapshot()[-1].verdict == CAGED
    monkeypatch.undo()
    c.verdict_for(c.publish(OPEN))
    c.markers.wait_for(lambda ms: ms, 10, 'markers once they build again')


def test_a_bug_in_a_callback_does_not_reach_the_executor(make_cage, monkeypatch):
    """
    An exception in the intake (here: the converter breaks) is counted and logged.

    The executor keeps spinning, so the next message is taken.
    """
    c = make_cage()

    def broken(*_a, **_k):
        raise AttributeError("'NoneType' object has no attribute 'get'")

    monkeypatch.setattr(monitor_core, 'joint_update', broken)
    c.publish(CLOSED)
    c.wait_stats(lambda s: s.internal_errors == 1, 10, "the callback's error to be counted")
    assert 'joint_states callback: internal error: AttributeError' in c.node.stats().last_error
    monkeypatch.undo()
    v = c.verdict_for(c.publish(CLOSED))
    assert v.verdict == CAGED


SLOW = {'orientation_samples': 4608}  # about 1-3 s on the 2 mm grid


def _novel_closed() -> dict:
    """
    Return the closed posture, moved a little.

    A posture no cache (the node's, the engine's) has seen.
    """
    return {**CLOSED, J0: CLOSED[J0] + 1e-4 * (1 + next(_ids))}


def _slow_request(c):
    return c.request(joints=_novel_closed(), **SLOW)


def test_client_destroyed_mid_call(closed_cage, g):
    """
    A client that goes away before its answer.

    The node finishes, drops the answer, and serves the others.
    """
    c = closed_cage
    doomed = g.helper(f'doomed_{next(_ids)}')
    client = doomed.create_client(CheckCage, f'/{c.name}/check_cage')
    assert client.wait_for_service(timeout_sec=10)
    client.call_async(_slow_request(c))
    c.wait_stats(lambda s: s.queries_in_flight == 1, 10, 'the doomed call to start')
    doomed.destroy_client(client)
    g.executor.remove_node(doomed)
    g.nodes.remove(doomed)
    doomed.destroy_node()
    answered = c.node.stats().queries_answered
    # meanwhile and afterwards the node serves others
    r = c.call(c.request(joints=OPEN), timeout=30)
    assert r.success and r.verdict.verdict == ESCAPES
    c.wait_stats(lambda s: s.queries_in_flight == 0 and s.queries_answered >= answered + 2, 30,
                 'the doomed call to be finished')
    v = c.verdict_for(c.publish(OPEN))
    assert v.verdict == ESCAPES


CLIENT_SCRIPT = textwrap.dedent("""
    import sys, time
    import rclpy
    from cage_ros_interfaces.srv import CheckCage
    rclpy.init()
    node = rclpy.create_node("doomed_client_process")
    client = node.create_client(CheckCage, sys.argv[1])
    assert client.wait_for_service(timeout_sec=30)
    time.sleep(1.0)  # let discovery settle both ways: a request sent before it may be lost
    req = CheckCage.Request()
    req.object_pose.pose.position.z = 0.015
    req.object_pose.pose.orientation.w = 1.0
    req.nominal = True
    req.orientation_samples = 4608
    req.joint_state.name = sys.argv[2].split(",")
    req.joint_state.position = [float(v) for v in sys.argv[3].split(",")]
    client.call_async(req)
    print("sent", flush=True)
    time.sleep(120)
""")


def test_client_process_killed_mid_call(closed_cage):
    """
    A client killed during its call holds nothing up.

    The client's process is killed (SIGKILL: no goodbye on the DDS graph) while its call is
    computed: nothing waits for it, and the node answers the next clients.
    """
    c = closed_cage
    posture = _novel_closed()
    proc = start_process([sys.executable, '-c', CLIENT_SCRIPT, f'/{c.name}/check_cage',
                          ','.join(posture), ','.join(repr(v) for v in posture.values())])
    try:
        line = proc.stdout.readline()
        assert line.strip() == 'sent', line + proc.stdout.read()
        c.wait_stats(lambda s: s.queries_in_flight == 1, 30, "the client process's call to start")
        answered = c.node.stats().queries_answered
        proc.kill()
        proc.wait(timeout=10)
        c.wait_stats(lambda s: s.queries_in_flight == 0 and s.queries_answered == answered + 1, 30,
                     "the dead client's call to be finished")
        t0 = time.monotonic()
        r = c.call(c.request(joints=OPEN), timeout=30)
        assert r.success and r.verdict.verdict == ESCAPES
        assert time.monotonic() - t0 < 10, 'the next call waited for the dead client'
        v = c.verdict_for(c.publish(OPEN))
        assert v.verdict == ESCAPES
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ============================================================================ signals


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_mid_computation_ends_the_process_within_a_second(sig):
    """
    SIGINT/SIGTERM while the monitor computes and a service call is being answered.

    The process exits (status 0, no traceback) within 1 s of the signal.
    """
    proc = start_process(node_command('voxel_size:=0.002', 'orientation_samples:=4608',
                                      'mode:=nominal', 'diagnostics_period:=0.1'))
    try:
        with graph() as gr:
            h = gr.helper(f'signal_test_{next(_ids)}')
            verdicts = Recorder(h, CageVerdict, '/cage_node/verdict', LATEST_STATE_QOS)
            diags = Recorder(h, DiagnosticArray, '/diagnostics', 10)
            verdicts.wait_for(lambda ms: ms, 30, "the node's latched first verdict (is it up?)")
            pub = h.create_publisher(JointState, '/joint_states', reliable())
            wait_until(lambda: pub.get_subscription_count() >= 1, 10, 'cage_node to subscribe')
            first = joint_state(CLOSED, 3 * S)

            def answered(ms):
                hits = [m for m in ms if stamp_to_ns(m.header.stamp) == 3 * S]
                if not hits:
                    pub.publish(first)  # best effort: resend until it is taken
                return hits

            verdicts.wait_for(answered, 60, "the first verdict (the engine's worker pool is up)")

            def values(m):
                return {kv.key: kv.value for s in m.status for kv in s.values}

            n_diag = len(diags.snapshot())
            time.sleep(0.3)  # let the last resend of the first state arrive
            diags.wait_for(lambda ms: len(ms) > n_diag + 1, 10, 'fresh diagnostics')
            accepted0 = int(values(diags.snapshot()[-1])['joint_states_accepted'])
            client = h.create_client(CheckCage, '/cage_node/check_cage')
            assert client.wait_for_service(timeout_sec=10)
            req = CheckCage.Request()
            req.object_pose.pose.position.z = 0.015
            req.object_pose.pose.orientation.w = 1.0
            req.nominal = True
            req.orientation_samples = 36864  # tens of seconds: certainly running at the signal
            req.joint_state = joint_state(OPEN)
            call = client.call_async(req)
            pub.publish(joint_state(OPEN, 4 * S))  # the monitor's next computation

            def busy(ms):
                v = values(ms[-1])
                if v['queries_in_flight'] == '1' and int(v['joint_states_accepted']) > accepted0:
                    return True
                if not any(stamp_to_ns(m.header.stamp) == 4 * S for m in verdicts.snapshot()):
                    pub.publish(joint_state(OPEN, 4 * S))
                return False

            diags.wait_for(busy, 30, 'the node to be computing the query and the new state')
            time.sleep(0.2)
            assert not any(stamp_to_ns(m.header.stamp) == 4 * S for m in verdicts.snapshot()), \
                'the monitor finished before the signal: make its computation longer'
            assert not call.done()
            t0 = time.monotonic()
            proc.send_signal(sig)
            try:
                out, _ = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                out = kill_process_group(proc)
                raise AssertionError('cage_node did not exit within 30 s of '
                                     f'{sig!r}:\n{out[-3000:]}') from None
            took = time.monotonic() - t0
            if call.done():  # the answer, if the node still sent one, says why
                r = call.result()
                assert not r.success and 'shutting down' in r.message, r.message
        print(f'\n{signal.Signals(sig).name} mid-computation: cage_node exited {took:.3f} s after '
              'the signal')
        assert proc.returncode == 0, f'exit status {proc.returncode}:\n{out[-3000:]}'
        assert 'Traceback' not in out and 'Exception' not in out, out[-3000:]
        assert took < 1.0, f'cage_node took {took:.2f} s to exit after {sig!r}'
    finally:
        if proc.poll() is None:
            kill_process_group(proc)
