"""
Fuzzing cage_node's entry points with hypothesis.

Joint_states, ~/object_pose, ~/check_cage and parameters set at run time.

Every input must be used or refused with a reason; nothing may raise, hang, or change the
state other than as the rules say.  The tests keep their own model of the rules (written
from the node's docstring, not from its code) and compare the node with it after every
input.  Most inputs go straight to the entry points the callbacks run
(``take_joint_state``, ``take_object_pose``, ``answer``, ``set_parameters``), so hundreds
cost seconds; one test sends requests over DDS through a real client.

Bounded for CI (a few dozen inputs each); ``CAGE_ROS_FUZZ_FACTOR=20`` is the long run.
"""

from __future__ import annotations

import itertools
import math
import re

import pytest

hypothesis = pytest.importorskip('hypothesis')
from hypothesis import given, note  # noqa: E402, I100
from hypothesis import strategies as st  # noqa: E402
from node_harness import (  # noqa: E402, F401 (watchdog: an autouse fixture)
    Cage, CLOSED, fuzz_settings, joint_state, PAPER, PAPER_JOINTS, watchdog)

pytest.importorskip('rclpy')
from builtin_interfaces.msg import Time  # noqa: E402, I100
from cage_ros.monitor.intake import MAX_JOINT_NAMES  # noqa: E402
from cage_ros.ros.node import PARAMETERS  # noqa: E402
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402
from cage_ros_interfaces.srv import CheckCage  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

# Absurd inputs (1e308 m, say) make numpy warn of overflow inside the engine before the
# node refuses them; the refusal is what is tested here.
pytestmark = [pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning'),
              pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')]

LIMITS = PAPER.limits()
#: the joint_limit_tolerance default (rad; the paper hand's joints are all revolute)
LIMIT_TOLERANCE = 0.05
BASE = 'hand_base'
#: a coarse grid so that the requests that are answered take a few tens of milliseconds
FUZZ_PARAMS = {'voxel_size': 0.004, 'orientation_samples': 72, 'mode': 'nominal',
               'time_budget': 0.5, 'memory_budget': 96 * 2**20}
_ids = itertools.count()
COUNTS: dict[str, int] = {}


def _count(what: str) -> None:
    COUNTS[what] = COUNTS.get(what, 0) + 1


@pytest.fixture(scope='module', autouse=True)
def report_counts():
    yield
    print('\nfuzz inputs tried: ' + ', '.join(f'{k} {v}' for k, v in sorted(COUNTS.items())))


def fresh_node(g, **params):
    return g.cage_node(f'cage_fuzz{next(_ids)}', **{**FUZZ_PARAMS, **params})


# ============================================================================ strategies

#: text as ROS strings carry it (no NUL, no lone surrogates: neither survives serialisation)
ros_text = st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
                   max_size=12)
joint_names = st.one_of(st.sampled_from(PAPER_JOINTS), st.sampled_from(PAPER_JOINTS),
                        st.sampled_from(['', 'arm_joint1', 'finger0_joint1 ', 'FINGER0_JOINT1',
                                         'finger9_joint1']),
                        ros_text)
EDGE_FLOATS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0, math.pi / 2,
               math.nextafter(math.pi / 2, 4.0), -math.pi / 2 - 1e-9]
positions = st.one_of(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.sampled_from(EDGE_FLOATS),
                      st.floats(allow_nan=True, allow_infinity=True))


def _near(n: int):
    """Return a length: mostly ``n`` (a well-formed message), sometimes anything near it."""
    return st.one_of(st.just(n), st.just(n), st.just(n), st.integers(0, n + 2))


@st.composite
def stamps(draw) -> Time:
    sec = draw(st.one_of(st.integers(0, 6), st.integers(0, 6), st.just(0),
                         st.integers(-2**31, 2**31 - 1)))
    nanosec = draw(st.one_of(st.integers(0, 999_999_999), st.just(0), st.integers(0, 2**32 - 1)))
    return Time(sec=sec, nanosec=nanosec)


def _js_fault(draw, msg: JointState) -> None:
    """Set one part of a joint_states message to an edge or bad value."""
    n = len(msg.name)
    kind = draw(st.sampled_from(['name', 'name', 'position', 'position', 'length', 'velocity',
                                 'effort',
                                 'empty', 'stamp', 'stamp']))
    if kind == 'name' and n:
        names = list(msg.name)
        names[draw(st.integers(0, n - 1))] = draw(joint_names)
        msg.name = names
    elif kind == 'position' and msg.position:
        pos = list(msg.position)
        pos[draw(st.integers(0, len(pos) - 1))] = draw(positions)
        msg.position = pos
    elif kind == 'length':
        msg.position = (list(msg.position) + [0.0] * 3)[:draw(st.integers(0, n + 2))]
    elif kind in ('velocity', 'effort'):
        setattr(msg, kind, [0.0] * draw(st.integers(0, n + 2)))
    elif kind == 'empty':
        msg.name, msg.position = [], []
    elif kind == 'stamp':
        msg.header.stamp = draw(stamps())


@st.composite
def joint_state_sequences(draw, max_len: int = 25) -> list[JointState]:
    """
    Return a list of messages as publishers send them, with 0 to 2 faults each.

    Messages as publishers send them (some of the hand's joints, maybe an arm's, stamps
    mostly increasing, sometimes stepping back a little or a lot), with 0 to 2 faults each.
    """
    t = draw(st.integers(0, 5 * 10**9))
    out = []
    for _ in range(draw(st.integers(1, max_len))):
        names = draw(st.lists(st.sampled_from(PAPER_JOINTS), min_size=0, max_size=32, unique=True))
        names += draw(st.lists(st.sampled_from(['arm_joint1', 'arm_joint2', 'wrist']), max_size=3,
                               unique=True))
        names = draw(st.permutations(names))
        msg = JointState()
        msg.name = names
        msg.position = [draw(st.floats(-2.0, 2.0)) for _ in names]
        k = draw(st.sampled_from([0, 0, len(names)]))
        msg.velocity, msg.effort = [0.0] * k, [0.0] * draw(st.sampled_from([0, k]))
        t += draw(st.sampled_from([1_000_000, 1_000_000, 0, -500_000_000, -3_000_000_000,
                                   20_000_000]))
        t = max(t, 0)
        msg.header.stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        for fault in range(draw(st.sampled_from([0, 0, 0, 1, 2]))):
            _js_fault(draw, msg)
        out.append(msg)
    return out


# ============================================================================ the intake model


class IntakeModel:
    """The joint-state rules of the node's docstring, kept independently of the node."""

    def __init__(self):
        self.joints: dict[str, float] = {}
        self.stamps: dict[str, int] = {}

    def apply(self, msg: JointState, now_ns: int) -> tuple[str, list[str]]:
        """``(outcome, patterns)``: the expected outcome and the refusal reasons that apply."""
        names, pos = list(msg.name), list(msg.position)
        n = len(names)
        reasons = []
        if n > MAX_JOINT_NAMES:
            reasons.append(r'more than \d+')
        if n == 0:
            reasons.append(r'no joint names')
        if len(pos) != n:
            reasons.append(r'\d+ joint names but \d+ positions')
        if len(msg.velocity) not in (0, n):
            reasons.append(r'velocity values')
        if len(msg.effort) not in (0, n):
            reasons.append(r'effort values')
        if len(set(names)) != n:
            reasons.append(r'duplicate joint name')
        if '' in names:
            reasons.append(r'joint name #\d+ is empty')
        hand = {k: float(v) for k, v in zip(names, pos) if k in LIMITS}
        if any(not math.isfinite(v) for v in hand.values()):
            reasons.append(r'non-finite position')
        if any(
            math.isfinite(v)
            and not LIMITS[k][0] - LIMIT_TOLERANCE <= v <= LIMITS[k][1] + LIMIT_TOLERANCE
            for k, v in hand.items()
        ):
            reasons.append(r'far outside the URDF limits')
        sec, nsec = msg.header.stamp.sec, msg.header.stamp.nanosec
        if sec < 0 or nsec >= 1_000_000_000:
            reasons.append(r'not a valid time')
        if reasons:
            return 'refused', reasons
        if not hand:
            return 'ignored', []
        stamp = sec * 1_000_000_000 + nsec or now_ns
        newest = max((self.stamps[j] for j in hand if j in self.stamps), default=None)
        if newest is not None and 0 < newest - stamp <= 1_000_000_000:
            return 'refused', [r'late \(out-of-order\)']
        for j, v in hand.items():
            lo, hi = LIMITS[j]
            self.joints[j] = min(max(v, lo), hi)
            self.stamps[j] = stamp
        return 'accepted', []


@pytest.fixture(scope='module')
def intake_node(g):
    return fresh_node(g)


@fuzz_settings(40)
@given(msgs=joint_state_sequences())
def test_fuzz_joint_states(intake_node, msgs):
    """
    Sequences of joint_states.

    Each used, ignored or refused exactly as the rules say, the merged state always equal to the
    model's, every refusal with its reason.
    """
    node = intake_node
    # each sequence starts from no state at all: a new model, the node's state cleared
    node.monitor.clear_joints()
    model = IntakeModel()
    errors0 = node.stats().internal_errors
    for msg in msgs:
        now = node.get_clock().now().nanoseconds
        expected, patterns = model.apply(msg, now)
        outcome, reason = node.take_joint_state(msg)
        _count(f'joint_states ({outcome})')
        note(f'{list(msg.name)[:6]} {list(msg.position)[:6]} v{len(msg.velocity)} '
             f'e{len(msg.effort)} '
             f'stamp {msg.header.stamp.sec}.{msg.header.stamp.nanosec}: {outcome} {reason!r}')
        assert outcome == expected, f'expected {expected} ({patterns}), got {outcome}: {reason}'
        if outcome == 'refused':
            assert any(re.search(p, reason) for p in patterns), (
                f'reason {reason!r} is none of {patterns}'
            )
            assert len(reason) < 1000, 'a refusal must not quote the whole input'
        assert node.joint_positions() == model.joints
    assert node.stats().internal_errors == errors0


@fuzz_settings(30)
@given(n=st.sampled_from([MAX_JOINT_NAMES, MAX_JOINT_NAMES + 1, 50_000]),
       hand_first=st.booleans(), dup=st.booleans())
def test_fuzz_huge_joint_states(intake_node, n, hand_first, dup):
    """
    Messages at and over the size limit.

    The limit holds exactly, and checking costs a single pass (a duplicate among 50 000 names is
    found at once).
    """
    _count('huge joint_states (10 000 to 50 000 names)')
    names = [f'other_{i}' for i in range(n)]
    if hand_first:
        names[:len(PAPER_JOINTS)] = PAPER_JOINTS
    if dup:
        names[-1] = names[0]
    msg = joint_state({})
    msg.name = names
    msg.position = [0.1] * n
    before = intake_node.joint_positions()
    outcome, reason = intake_node.take_joint_state(msg)
    if n > MAX_JOINT_NAMES:
        assert outcome == 'refused' and f'{n} joint names (more than {MAX_JOINT_NAMES})' in reason
    elif dup:
        first = names[0]
        assert outcome == 'refused' and f"duplicate joint name(s) '{first}'" in reason, reason
    else:
        assert outcome == ('accepted' if hand_first else 'ignored'), reason
    if outcome != 'accepted':
        assert intake_node.joint_positions() == before


# ============================================================================ object poses

frames = st.one_of(st.sampled_from(['', BASE, BASE, '', 'world', '/hand_base', 'hand_base ']),
                   ros_text)
coords = st.one_of(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.sampled_from(EDGE_FLOATS),
                   st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def quaternions(draw):
    kind = draw(st.sampled_from(['unit', 'unit', 'identity', 'raw', 'scaled']))
    if kind == 'identity':
        return (0.0, 0.0, 0.0, 1.0)
    if kind == 'raw':
        return tuple(draw(st.lists(coords, min_size=4, max_size=4)))
    v = draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4))
    norm = math.sqrt(sum(x * x for x in v))
    if norm < 1e-3:
        return (0.0, 0.0, 0.0, 1.0)
    scale = draw(st.sampled_from([1.0, 1.0, 1.0 + 5e-4, 1.0 - 5e-4, 1.002, 0.5, 0.0]))
    return tuple(x / norm * (scale if kind == 'scaled' else 1.0) for x in v)


def pose_msg(frame, position, q) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = position
    o.x, o.y, o.z, o.w = q
    return msg


def pose_reasons(frame, position, q) -> list[str]:
    """Return the refusal reasons that apply to a pose (the documented rules)."""
    reasons = []
    if frame not in ('', BASE):
        reasons.append(r'frame_id is .*base frame')
    if not all(math.isfinite(v) for v in position):
        reasons.append(r'position must be 3 finite numbers')
    if not all(math.isfinite(v) for v in q):
        reasons.append(r'orientation must be 4 finite numbers')
    elif abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
        reasons.append(r'not unit length')
    return reasons


@st.composite
def object_poses(draw):
    """(frame, position, quaternion): a good pose (inside the box or not), or one with a fault."""
    frame = draw(st.sampled_from(['', BASE]))
    position = draw(st.tuples(st.floats(-0.08, 0.08), st.floats(-0.08, 0.08),
                              st.floats(-0.05, 0.1)))
    q = draw(quaternions().filter(lambda q: abs(math.sqrt(sum(v * v for v in q)) - 1) < 1e-6))
    fault = draw(st.sampled_from([None, None, 'frame', 'position', 'orientation']))
    if fault == 'frame':
        frame = draw(frames)
    elif fault == 'position':
        position = draw(st.tuples(coords, coords, coords))
    elif fault == 'orientation':
        q = draw(quaternions())
    return frame, position, q


@fuzz_settings(40)
@given(pose=object_poses())
def test_fuzz_object_poses(intake_node, pose):
    frame, position, q = pose
    node = intake_node
    before = node.object_pose()
    outcome, reason = node.take_object_pose(pose_msg(frame, position, q))
    _count(f'object poses ({outcome})')
    reasons = pose_reasons(frame, position, q)
    if reasons:
        assert outcome == 'refused' and any(re.search(p, reason) for p in reasons), (
            outcome,
            reason,
            reasons,
        )
        assert len(reason) < 1000
        after = node.object_pose()
        assert (after[0] == before[0]).all() and (after[1] == before[1]).all(), (
            'a refused pose changed the state'
        )
    else:
        assert outcome == 'accepted', reason
        p, o = node.object_pose()
        assert p.tolist() == list(position)
        assert o.tolist() == pytest.approx([v / math.sqrt(sum(x * x for x in q)) for v in q])


# ============================================================================ the service

SERVICE_VOXELS = [0.0, -0.0, -1.0, math.nan, math.inf, -math.inf, 5e-324, 1e-300, 1e-9, 9.99e-6,
                  1e-5, 1e-4, 0.05, 0.5, 1.0, math.nextafter(1.0, 2.0), 1e300]
SOLID_DIMS = {1: 3, 2: 1, 3: 2, 4: 2}


def _what_if(draw, names=None) -> JointState:
    js = JointState()
    js.name = list(PAPER_JOINTS) if names is None else names
    js.position = [draw(st.floats(*LIMITS[n])) if n in LIMITS else 0.0 for n in js.name]
    js.header.stamp = Time(sec=draw(st.integers(0, 100)),
                           nanosec=draw(st.integers(0, 999_999_999)))
    return js


def _fault_pose(draw, req):
    pose = draw(st.sampled_from(['frame', 'position', 'orientation']))
    if pose == 'frame':
        req.object_pose.header.frame_id = draw(frames)
    elif pose == 'position':
        p = req.object_pose.pose.position
        p.x, p.y, p.z = draw(st.tuples(coords, coords, coords))
    else:
        o = req.object_pose.pose.orientation
        o.x, o.y, o.z, o.w = draw(quaternions())


def _fault_joints(draw, req):
    js = req.joint_state
    if not js.name:
        if draw(st.booleans()):
            js.position = [0.1]  # positions but no names
            return
        js = req.joint_state = _what_if(draw, draw(st.lists(joint_names, min_size=1, max_size=8)))
    n = len(js.name)
    kind = draw(st.sampled_from(['name', 'position', 'length', 'velocity', 'effort']))
    if kind == 'name':
        names = list(js.name)
        names[draw(st.integers(0, n - 1))] = draw(joint_names)
        js.name = names
    elif kind == 'position':
        pos = list(js.position)
        pos[draw(st.integers(0, n - 1))] = draw(positions)
        js.position = pos
    elif kind == 'length':
        js.position = (list(js.position) + [0.0] * 3)[:draw(st.integers(0, n + 2))]
    else:
        setattr(js, kind, [0.0] * draw(st.integers(0, n + 2)))


def _fault_object(draw, req):
    kind = draw(st.sampled_from([1, 2, 3, 4, 5, 6, 255]))
    count = draw(st.one_of(st.just(SOLID_DIMS.get(kind, 1)), st.integers(0, 3)))
    req.object.type = kind
    req.object.dimensions = draw(st.lists(
        st.one_of(st.floats(0.004, 0.03),
                  st.sampled_from([0.0, -0.01, math.nan, math.inf, 11.0, 10.0, 1e-300])),
        min_size=count, max_size=count))


def _fault_orientations(draw, req):
    req.orientation_samples = draw(st.one_of(st.sampled_from([1, 71, 73, 100, 575, 2**32 - 1]),
                                             st.integers(0, 2**32 - 1)))


def _fault_voxel(draw, req):
    req.voxel_size = draw(st.one_of(st.sampled_from(SERVICE_VOXELS),
                                    st.floats(allow_nan=True, allow_infinity=True)))


FAULTS = [_fault_pose, _fault_joints, _fault_object, _fault_orientations, _fault_voxel]


@st.composite
def requests(draw) -> CheckCage.Request:
    """Return a request that can be answered, then 0 to 2 fields set to edge or bad values."""
    req = CheckCage.Request()
    req.object_pose.header.frame_id = draw(st.sampled_from(['', BASE]))
    p = req.object_pose.pose.position
    p.x, p.y, p.z = draw(st.one_of(st.just((0.0, 0.0, 0.015)),
                                   st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.03),
                                             st.floats(0.0, 0.05))))
    o = req.object_pose.pose.orientation
    o.x, o.y, o.z, o.w = draw(
        quaternions().filter(lambda q: abs(math.sqrt(sum(v * v for v in q)) - 1) < 1e-6)
    )
    what_if = draw(st.sampled_from(['latest', 'latest', 'all', 'some']))
    if what_if == 'all':
        req.joint_state = _what_if(draw)
    elif what_if == 'some':
        req.joint_state = _what_if(draw,
                                   draw(st.lists(st.sampled_from(PAPER_JOINTS), min_size=1,
                                                 max_size=6,
                                                 unique=True)))
    if draw(st.booleans()):
        req.object.type = kind = draw(st.sampled_from([1, 2, 3, 4]))
        req.object.dimensions = draw(st.lists(st.floats(0.004, 0.03), min_size=SOLID_DIMS[kind],
                                              max_size=SOLID_DIMS[kind]))
    req.orientation_samples = draw(st.sampled_from([0, 0, 72, 576]))
    req.voxel_size = draw(st.one_of(st.just(0.0), st.floats(0.003, 0.02)))
    req.nominal = draw(st.booleans())
    for fault in draw(st.lists(st.sampled_from(FAULTS), max_size=2)):
        fault(draw, req)
    return req


def request_reasons(req: CheckCage.Request) -> list[str]:
    """
    Return the refusal reasons that apply to a request (the documented rules).

    [] when it can be answered as far as the node's own checks go.
    """
    pose = req.object_pose.pose
    position = (pose.position.x, pose.position.y, pose.position.z)
    o = pose.orientation
    reasons = pose_reasons(req.object_pose.header.frame_id, position, (o.x, o.y, o.z, o.w))
    js = req.joint_state
    names, pos = list(js.name), list(js.position)
    if not names and pos:
        reasons.append(r'positions but no names')
    if names:
        if len(pos) != len(names):
            reasons.append(r'\d+ names but \d+ positions')
        if len(js.velocity) not in (0, len(names)) or len(js.effort) not in (0, len(names)):
            reasons.append(r'velocity values|effort values')
        if len(set(names)) != len(names):
            reasons.append(r'duplicate joint name')
        if '' in names:
            reasons.append(r'joint name #\d+ is empty')
        if any(n not in LIMITS for n in names):
            reasons.append(r'unknown joint name')
        given_ = [(n, p) for n, p in zip(names, pos) if n in LIMITS]
        if any(not math.isfinite(p) for _, p in given_):
            reasons.append(r'positions must be finite')
        elif any(not LIMITS[n][0] <= p <= LIMITS[n][1] for n, p in given_):
            reasons.append(r'outside the joint limits')
    kind, dims = req.object.type, list(req.object.dimensions)
    if kind not in (0, 1, 2, 3, 4):
        reasons.append(r'unsupported SolidPrimitive type')
    elif kind:
        if len(dims) != SOLID_DIMS[kind]:
            reasons.append(r'expected \d dimension')
        else:
            if any(not (math.isfinite(d) and d > 0) for d in dims):
                reasons.append(r'dimensions must be finite and > 0')
            if any(d > 10 for d in dims):
                reasons.append(r'larger than 10 m')
    if req.orientation_samples not in (0, 72, 576, 4608, 36864):
        reasons.append(r'orientation_samples must be 0 .* or one of')
    v = req.voxel_size
    if not (v == 0 or 1e-5 <= v <= 1.0):
        reasons.append(r'voxel_size must be 0 .* from 1e-05 to 1 in metres')
    return reasons


#: refusals that only the engine can decide (they depend on the geometry and the grid)
ENGINE_REASONS = (r'outside the position box',
                  r'needs about [\d.]+ [KMGTP]?i?B .*more than the budget',
                  r'holds fewer than 3 voxels')


def check_response(req, r, monitored_before, node) -> str:
    reasons = request_reasons(req)
    note(f'request reasons {reasons}; response success={r.success} {r.message!r}')
    if r.success:
        assert not reasons, f'answered a request that must be refused ({reasons})'
        assert r.message == '' and r.verdict.verdict in (CageVerdict.CAGED, CageVerdict.ESCAPES,
                                                         CageVerdict.UNCERTAIN,
                                                         CageVerdict.IN_COLLISION)
        outcome = 'answered'
    else:
        assert (
            r.verdict.verdict == CageVerdict.UNKNOWN
            and r.message
            and r.verdict.detail == r.message
        )
        assert 'internal error' not in r.message, r.message
        assert len(r.message) < 1000, 'a refusal must not quote the whole request'
        allowed = reasons or list(ENGINE_REASONS)
        assert any(re.search(p, r.message) for p in allowed), f'{r.message!r} is none of {allowed}'
        outcome = 'refused'
    assert node.joint_positions() == monitored_before, 'a query changed the monitored state'
    return outcome


@pytest.fixture(scope='module')
def service_cage(g):
    helper = g.helper('fuzz_service_helper')
    cage = Cage(g, helper, f'cage_fuzz{next(_ids)}', **FUZZ_PARAMS)
    cage.node.take_joint_state(joint_state(CLOSED, 1_000_000_000))
    yield cage
    cage.close()


@fuzz_settings(40)
@given(req=requests())
def test_fuzz_service_requests(service_cage, req):
    """
    Requests at and beyond every field's edge, answered in this thread as the service does.

    Answered, or refused with the reason the rules give; never an internal error.
    """
    node = service_cage.node
    before = node.joint_positions()
    r = node.answer(req)
    _count(f'check_cage requests ({check_response(req, r, before, node)})')


@fuzz_settings(25)
@given(req=requests())
def test_fuzz_service_over_dds(service_cage, req):
    """The same requests through a real client: every one answered within its timeout."""
    node = service_cage.node
    before = node.joint_positions()
    r = service_cage.call(req, timeout=30)
    _count(f'check_cage over DDS ({check_response(req, r, before, node)})')


def test_service_still_answers_after_the_fuzz(service_cage):
    c = service_cage
    r = c.call(c.request())
    assert r.success and r.verdict.verdict == CageVerdict.CAGED, r.message
    assert c.node.stats().internal_errors == 0
    assert c.node.stats().queries_in_flight == 0


# ============================================================================ parameters

SPECS = {p.name: p for p in PARAMETERS}
any_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63 - 1), st.booleans(),
    ros_text,
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=5))
TYPED = {
    'double': st.one_of(st.sampled_from([0.0, -1.0, 1e-6, 1e-5, 0.002, 0.003, 0.5, 1.0, 20.0,
                                         1e300]
                                        + EDGE_FLOATS), st.floats(0.0, 2.0)),
    'integer': st.one_of(st.sampled_from([0, 1, -1, 72, 576, 4608, 100, 2**20, 2**40, 2**40 + 1,
                                          2**63 - 1]),
                         st.integers(-10, 10**6)),
    'string': st.one_of(ros_text,
                        st.sampled_from(['paper', '', ' ', 'box', 'sphere', 'cylinder', 'cone',
                                         'mesh',
                                         'torus', 'nominal', 'certified', '<robot',
                                         "<robot name='x'/>",
                                         '/', '.', 'hand base', 'hand_base', 'tab\there'])),
    'bool': st.booleans(),
    'double_array': st.lists(st.one_of(st.floats(-0.05, 0.05), st.floats(0.001, 0.05),
                                       st.sampled_from(EDGE_FLOATS)),
                             min_size=1, max_size=5),
}


@st.composite
def parameter_changes(draw):
    """
    (name, value).

    Mostly a value of the parameter's type (edge values included), sometimes one of any type.
    """
    name = draw(st.sampled_from(sorted(SPECS)))
    typed = TYPED[SPECS[name].type]  # the table's types are these names
    return name, draw(st.one_of(typed, typed, typed, any_value))


@pytest.fixture(scope='module')
def param_node(g):
    return fresh_node(g)  # no joint states: parameter changes cost no computation


@fuzz_settings(40)
@given(changes=st.lists(parameter_changes(), min_size=1, max_size=3))
def test_fuzz_parameters(param_node, changes):
    """
    Any value for any parameter.

    Accepted and in effect, or refused with a reason and the old configuration kept whole.
    """
    node = param_node
    _count('parameter sets')
    expected = dict(node.config.values)
    params = [Parameter(name, value=v) for name, v in changes]
    results = node.set_parameters(params)  # one at a time, in order, as rclpy applies them
    for (name, value), result in zip(changes, results):
        note(f'{name}={value!r}: {result.successful} {result.reason!r}')
        _count(f"parameter values ({'accepted' if result.successful else 'refused'})")
        if result.successful:
            expected[name] = value
        else:
            assert result.reason, f'{name}={value!r} refused without a reason'
            assert 'internal error' not in result.reason, result.reason
    got = node.config.values
    assert got.keys() == expected.keys()
    for name, value in expected.items():
        assert _same(got[name], value), f'{name}: {got[name]!r}, expected {value!r}'
        assert _same(node.get_parameter(name).value, value)


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or hasattr(a, 'tolist') or type(a).__name__ == 'array':
        return list(a) == list(b)
    return a == b or (
        isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    )


def test_parameters_after_the_fuzz_still_work(g, param_node):
    """Back to good values, the node computes as before."""
    node = param_node
    for spec in PARAMETERS:
        if spec.read_only:
            continue
        value = FUZZ_PARAMS.get(spec.name, spec.default)
        if node.config.values[spec.name] != value:
            result = node.set_parameters([Parameter(spec.name, value=value)])[0]
            assert result.successful, (spec.name, result.reason)
    req = CheckCage.Request()
    req.object_pose.pose.position.z = 0.015
    req.object_pose.pose.orientation.w = 1.0
    req.joint_state = joint_state(CLOSED)
    req.nominal = True
    r = node.answer(req)
    assert r.success and r.verdict.verdict == CageVerdict.CAGED, r.message
    assert node.stats().internal_errors == 0
