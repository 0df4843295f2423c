"""
The live monitor without ROS (cage_ros.monitor.core.CageMonitor), constructed directly.

Joint states are fed as plain names, positions and stamps; the outputs are recorded.  The
merging and stamp rules, the statistics and the service's validation are checked on the
monitor's state; the scheduling (skip within tolerance, quick answer then refinement, a
refinement abandoned for a newer state) with a stand-in engine whose answers are chosen
per time budget, so the sequence is deterministic; one test runs the real engine.
"""

from __future__ import annotations

import threading
import time

from cage_ros.engine.result import CageResult, Verdict
from cage_ros.model.hand import Hand
from cage_ros.monitor import core
from cage_ros.monitor.core import CageMonitor, Outputs, Request
from cage_ros.monitor.intake import Stamp
from cage_ros.monitor.params import build_config, ConfigError, NodeConfig, PARAMETERS
import numpy as np
import pytest

PAPER = Hand.paper()
JOINTS = PAPER.joint_names
CLOSED = PAPER.default_positions()
OPEN = {j: 0.0 for j in JOINTS}
S = 1_000_000_000  # ns per second


def config(**values) -> NodeConfig:
    v = {p.name: p.default for p in PARAMETERS}
    v.update(voxel_size=0.002, orientation_samples=576, mode='nominal')
    v.update(values)
    return build_config(v)


class Recorder(Outputs):
    """Keeps what the monitor hands out; waits for it (bounded)."""

    def __init__(self):
        self.items: list[tuple] = []
        self.cond = threading.Condition()

    def _add(self, item):
        with self.cond:
            self.items.append(item)
            self.cond.notify_all()

    def verdict(self, result, config, stamp_ns):
        self._add(('verdict', result.verdict.name, result.detail, stamp_ns))

    def unknown(self, detail, config, stamp_ns):
        self._add(('unknown', 'UNKNOWN', detail, stamp_ns))

    def markers(self, result, geometry, snapshot):
        self._add(('markers', result.verdict.name, '', snapshot.stamp_ns))

    def wait(self, pred, timeout=60.0, what='an output'):
        deadline = time.monotonic() + timeout
        with self.cond:
            while not pred(self.items):
                left = deadline - time.monotonic()
                assert left > 0, f'timed out waiting for {what}; got {self.items}'
                self.cond.wait(left)
            return list(self.items)

    def verdicts(self):
        with self.cond:
            return [i for i in self.items if i[0] in ('verdict', 'unknown')]


@pytest.fixture
def clock():
    now = {'ns': 1000 * S}
    return now


@pytest.fixture
def monitor(clock):
    m = CageMonitor(config(), Recorder(), clock_ns=lambda: clock['ns'])
    yield m
    m.stop()
    m.join(5)


def feed(m, joints: dict, sec: int = 0, nanosec: int = 0, **kw):
    return m.take_joint_state(list(joints), list(joints.values()), stamp=Stamp(sec, nanosec), **kw)


# ----------------------------------------------------------------------------- intake


def test_partial_messages_merge_and_unknown_joints_are_ignored(monitor):
    half = len(JOINTS) // 2
    first = {j: CLOSED[j] for j in JOINTS[:half]}
    second = {j: CLOSED[j] for j in JOINTS[half:]}
    assert feed(monitor, {**first, 'arm_joint': 3.0}, 10) == ('accepted', '')
    assert monitor.joint_positions() == first
    assert feed(monitor, second, 11) == ('accepted', '')
    assert monitor.joint_positions() == CLOSED
    assert feed(monitor, {'arm_joint': 1.0}, 12) == ('ignored', "none of the hand's joints")
    s = monitor.stats()
    assert (s.joint_states_accepted, s.joint_states_ignored, s.joint_states_refused) == (2, 1, 0)
    assert monitor.latest_stamp_ns() == 11 * S
    assert any('arm_joint' in text for _lvl,
               text in monitor.log.lines), 'an unknown name is reported'


def test_a_refused_message_changes_nothing(monitor):
    feed(monitor, CLOSED, 10)
    bad = dict(CLOSED)
    bad[JOINTS[0]] = float('nan')
    outcome, reason = feed(monitor, bad, 11)
    assert outcome == 'refused' and 'non-finite' in reason and reason.startswith('joint_states: ')
    far = dict(OPEN)
    far[JOINTS[1]] = 1e300
    outcome, reason = feed(monitor, far, 12)
    assert outcome == 'refused' and 'far outside the URDF limits' in reason
    outcome, reason = monitor.take_joint_state([JOINTS[0]], [0.1], stamp=Stamp(-1, 0))
    assert outcome == 'refused' and 'is not a valid time' in reason
    assert monitor.joint_positions() == CLOSED and monitor.latest_stamp_ns() == 10 * S
    s = monitor.stats()
    assert (s.joint_states_refused, s.joint_states_out_of_limits) == (3, 1)
    assert s.last_refusal == reason


def test_a_reading_just_past_a_limit_is_clamped_and_counted(monitor):
    j = JOINTS[0]
    upper = monitor.config.limits[j][1]
    outcome, reason = feed(monitor, {j: upper + 0.01}, 10)
    assert outcome == 'accepted' and 'clamped' in reason
    assert monitor.joint_positions() == {j: upper}
    assert monitor.stats().joint_states_clamped == 1


def test_stamp_rules_late_reset_future_and_zero(monitor, clock):
    j0, j1 = JOINTS[0], JOINTS[1]
    assert feed(monitor, {j0: 0.1}, 100)[0] == 'accepted'
    # late: older than the newest stamp of the same joint, by at most 1 s
    outcome, reason = feed(monitor, {j0: 0.2}, 99, 600_000_000)
    assert outcome == 'refused' and 'late (out-of-order)' in reason and '0.400 s older' in reason
    assert monitor.joint_positions() == {j0: 0.1}
    # order is per joint: another joint with an older stamp is new for that joint
    assert feed(monitor, {j1: 0.3}, 50)[0] == 'accepted'
    # a step back of more than 1 s: a clock reset, accepted with a note
    outcome, reason = feed(monitor, {j0: 0.4}, 90)
    assert outcome == 'accepted' and 'clock reset' in reason
    # more than 1 s ahead of the clock: accepted with a note
    clock['ns'] = 200 * S
    outcome, reason = feed(monitor, {j0: 0.5}, 205)
    assert outcome == 'accepted' and "ahead of the node's clock" in reason
    # a zero stamp is the clock's now
    clock['ns'] = 300 * S
    assert feed(monitor, {j0: 0.6}, 0) == ('accepted', '')
    assert monitor.latest_stamp_ns() == 300 * S
    s = monitor.stats()
    assert (s.joint_states_late, s.stamp_resets, s.stamps_in_future,
            s.joint_states_accepted) == (1, 1, 1, 5)
    assert monitor.joint_positions() == {j0: 0.6, j1: 0.3}


def test_joint_names_are_mapped_before_the_rules(clock):
    m = CageMonitor(config(joint_renames='q0:=' + JOINTS[0]), Recorder(),
                    clock_ns=lambda: clock['ns'])
    assert m.take_joint_state(['q0'], [0.25], stamp=Stamp(1, 0))[0] == 'accepted'
    assert m.joint_positions() == {JOINTS[0]: 0.25}


def test_object_pose_and_object(monitor):
    outcome, reason = monitor.take_object_pose(lambda cfg: (np.array([0.0, 0.0, 0.02]),
                                                            np.array([0.0, 0.0, 0.0, 1.0])))
    assert outcome == 'accepted'
    p, q = monitor.object_pose()
    assert p.tolist() == [0.0, 0.0, 0.02] and q.tolist() == [0.0, 0.0, 0.0, 1.0]

    from cage_ros.engine import objects
    from cage_ros.engine.objects import ShapeError

    def bad():
        raise ShapeError('a sphere needs 1 dimension, got 2')

    outcome, reason = monitor.take_object(bad, '~/object')
    assert (
        outcome == 'refused'
        and reason.startswith('~/object: a sphere needs')
        and 'is kept' in reason
    )
    sphere = objects.from_name('sphere', (0.01,))
    outcome, _ = monitor.take_object(lambda: (sphere, ('primitive', 'sphere', (0.01,)), ''),
                                     '~/object')
    assert outcome == 'accepted' and monitor.config.obj is sphere
    assert monitor.config.obj_key == ('topic', 'primitive', 'sphere', (0.01,))
    s = monitor.stats()
    assert (s.object_poses_accepted, s.objects_refused, s.objects_accepted) == (1, 1, 1)


def test_parameter_changes_are_validated_and_keep_the_joints_of_the_same_hand(monitor):
    feed(monitor, CLOSED, 10)
    version = monitor.config.version
    assert 'voxel_size' in monitor.change_parameters({'voxel_size': -1.0})
    assert monitor.config.version == version
    assert monitor.change_parameters({'joint_tolerance': 0.01,
                                      'object_position': [0.0, 0.0, 0.02]}) is None
    cfg = monitor.config
    assert cfg.version == version + 1 and cfg.joint_tolerance == 0.01
    assert monitor.joint_positions() == CLOSED
    assert monitor.object_pose()[0].tolist() == [0.0, 0.0, 0.02]


def test_node_config_is_typed():
    cfg = config(memory_budget=1 << 30, time_budget=3, publish_markers=False)
    assert isinstance(cfg.memory_budget, int) and isinstance(cfg.time_budget, float)
    assert cfg.time_budget == 3.0 and cfg.publish_markers is False
    assert cfg.max_queued_queries == 8 and cfg.require_all_joints is True
    with pytest.raises(AttributeError):
        cfg.no_such_parameter  # noqa: B018 - no dict behind __getattr__ any more
    with pytest.raises(ConfigError, match='mode must be one of'):
        config(mode='fast')


# ----------------------------------------------------------------------------- the service


def _request(**kw):
    """
    Return a request at the configured object pose, in nominal mode.

    (the monitor's fixture mode).
    """
    return Request(np.array([0.0, 0.0, 0.015]), np.array([0.0, 0.0, 0.0, 1.0]),
                   **{'nominal': True, **kw})


def test_service_requests_are_validated_in_the_monitor(monitor):
    answer = monitor.answer(lambda cfg: _request())
    assert not answer.success and answer.message.startswith('no joint state received yet')
    answer = monitor.answer(lambda cfg: _request(names=['nope'], positions=[0.0]))
    assert not answer.success and "unknown joint name(s) 'nope'" in answer.message
    j = JOINTS[0]
    answer = monitor.answer(lambda cfg: _request(names=[j], positions=[5.0]))
    # refused, not clamped
    assert not answer.success and 'outside the joint limits' in answer.message
    answer = monitor.answer(lambda cfg: _request(names=[j], positions=[0.1]))
    assert not answer.success and 'neither in the request nor received' in answer.message
    feed(monitor, CLOSED, 10)
    answer = monitor.answer(lambda cfg: _request(orientation_samples=100))
    assert not answer.success and answer.message.startswith('orientation_samples must be 0')
    answer = monitor.answer(lambda cfg: _request(voxel_size=2.0))
    assert not answer.success and answer.message.startswith('voxel_size must be 0')
    s = monitor.stats()
    assert (s.queries_refused, s.queries_answered, s.queries_in_flight) == (6, 0, 0)


def test_service_answers_and_shares_the_cache_with_the_worker(monitor):
    feed(monitor, CLOSED, 10)
    first = monitor.answer(lambda cfg: _request())
    assert first.success and first.result.verdict == Verdict.CAGED, first.message
    assert first.query.stamp is None and first.query.stamp_ns == 10 * S
    again = monitor.answer(lambda cfg: _request())
    assert again.result is first.result and monitor.stats().cache_hits == 1
    what_if = monitor.answer(lambda cfg: _request(names=list(OPEN), positions=list(OPEN.values()),
                                                  stamp="the request's stamp"))
    assert what_if.success and what_if.result.verdict == Verdict.ESCAPES
    assert what_if.query.stamp == "the request's stamp"
    monitor.start()  # the worker computes the same inputs as the first call: from the cache
    outputs = monitor.outputs
    outputs.wait(lambda items: any(i[0] == 'verdict' for i in items), what="the worker's verdict")
    assert outputs.verdicts()[0][1] == 'CAGED' and monitor.stats().cache_hits == 2


def test_busy_when_max_queued_queries_are_in_flight(monitor):
    feed(monitor, CLOSED, 10)
    release = threading.Event()
    inside = threading.Barrier(monitor.config.max_queued_queries + 1)

    def slow(cfg):
        inside.wait(10)
        release.wait(10)
        return _request()

    threads = [threading.Thread(target=monitor.answer,
                                args=(slow,)) for _ in range(monitor.config.max_queued_queries)]
    for t in threads:
        t.start()
    inside.wait(10)
    answer = monitor.answer(lambda cfg: _request())
    assert not answer.success and answer.message.startswith('busy: 8 queries')
    release.set()
    for t in threads:
        t.join(60)
    assert monitor.stats().queries_in_flight == 0


# ----------------------------------------------------------------------------- scheduling


class StandIn:
    """Stands in for check_cage: the verdict for each time budget, and every call recorded."""

    def __init__(self, by_budget: dict, hold: dict | None = None):
        self.by_budget = by_budget
        self.calls: list[float] = []
        self.hold = hold or {}  # time budget -> an Event the computation waits for

    def __call__(self, geometry, obj, position, orientation, *, grid, mode, progress,
                 memory_budget,
                 time_budget):
        self.calls.append(time_budget)
        hold = self.hold.get(time_budget)
        if hold is not None:  # a long computation: it reports progress while it waits
            while not hold.wait(0.01):
                progress(0, 1)
        verdict = self.by_budget[time_budget]
        return CageResult(verdict=verdict, certified=verdict != Verdict.UNCERTAIN,
                          free_components=1,
                          caged_volume=0.0, orientation_samples=576, orientations_evaluated=1,
                          voxel_size=0.002, mode=mode, detail=f'budget {time_budget:g}')


def certified_monitor(clock, engine, monkeypatch, **values):
    monkeypatch.setattr(core, 'check_cage', engine)
    m = CageMonitor(config(mode='certified', quick_time_budget=0.1, time_budget=5.0, **values),
                    Recorder(), clock_ns=lambda: clock['ns'])
    m.start()
    return m


def test_a_state_within_the_tolerances_is_not_computed_again(clock, monkeypatch):
    engine = StandIn({5.0: Verdict.CAGED, 0.1: Verdict.CAGED})
    m = certified_monitor(clock, engine, monkeypatch, joint_tolerance=0.01)
    try:
        feed(m, CLOSED, 10)
        m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 1)
        feed(m, {JOINTS[0]: CLOSED[JOINTS[0]] + 0.005}, 11)  # within joint_tolerance
        feed(m, {JOINTS[0]: CLOSED[JOINTS[0]] + 0.05}, 12)  # beyond it
        m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 2)
        time.sleep(0.2)  # the worker has nothing left to do
        assert engine.calls == [0.1,
                                0.1] and m.stats().computations == 2 and m.stats().refinements == 0
        assert [i[3] for i in m.outputs.verdicts()] == [10 * S, 12 * S]
    finally:
        m.stop()
        m.join(5)


def test_an_uncertain_quick_answer_is_refined_with_the_same_stamp(clock, monkeypatch):
    engine = StandIn({0.1: Verdict.UNCERTAIN, 5.0: Verdict.CAGED})
    m = certified_monitor(clock, engine, monkeypatch)
    try:
        feed(m, CLOSED, 10)
        items = m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 2)
        verdicts = [i for i in items if i[0] == 'verdict']
        assert [(v[1], v[2], v[3]) for v in verdicts] == [('UNCERTAIN', 'budget 0.1', 10 * S),
                                                          ('CAGED', 'budget 5', 10 * S)]
        assert engine.calls == [0.1, 5.0] and m.stats().refinements == 1
        # the same state once more, after a detour: the full answer is cached, so no quick one
        feed(m, OPEN, 11)
        m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 4)
        feed(m, CLOSED, 12)
        m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 5)
        assert m.outputs.verdicts()[-1][1:3] == ('CAGED', 'budget 5')
        assert m.stats().cache_hits == 1
    finally:
        m.stop()
        m.join(5)


def test_a_refinement_gives_way_to_a_newer_state(clock, monkeypatch):
    release = threading.Event()
    engine = StandIn({0.1: Verdict.UNCERTAIN, 5.0: Verdict.CAGED}, hold={5.0: release})
    m = certified_monitor(clock, engine, monkeypatch)
    try:
        feed(m, CLOSED, 10)
        deadline = time.monotonic() + 10
        while engine.calls != [0.1, 5.0]:  # the quick answer is out, the refinement runs
            assert time.monotonic() < deadline, engine.calls
            time.sleep(0.01)
        feed(m, OPEN, 11)  # a newer state: the refinement of the old one is abandoned
        items = m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 2)
        deadline = time.monotonic() + 10
        while len(engine.calls) < 4:  # the new state's quick answer, then its refinement
            assert time.monotonic() < deadline, engine.calls
            time.sleep(0.01)
        release.set()
        items = m.outputs.wait(lambda items: len([i for i in items if i[0] == 'verdict']) == 3)
        verdicts = [(i[1], i[3]) for i in items if i[0] == 'verdict']
        assert verdicts == [('UNCERTAIN', 10 * S), ('UNCERTAIN', 11 * S), ('CAGED', 11 * S)]
        assert engine.calls == [0.1, 5.0, 0.1, 5.0] and m.stats().refinements == 2
    finally:
        m.stop()
        m.join(5)


def test_a_failing_computation_publishes_unknown_and_the_worker_goes_on(clock, monkeypatch):
    calls = []

    def broken(*_a, **_k):
        calls.append(1)
        raise RuntimeError('boom')

    monkeypatch.setattr(core, 'check_cage', broken)
    m = CageMonitor(config(), Recorder(), clock_ns=lambda: clock['ns'])
    m.start()
    try:
        feed(m, CLOSED, 10)
        items = m.outputs.wait(lambda items: any(i[0] == 'unknown' for i in items))
        assert 'internal error in the monitor: RuntimeError: boom' in items[-1][2]
        s = m.stats()
        assert (s.internal_errors, s.computations_failed, s.last_failed) == (1, 1, True)
        assert m.diagnostics()[0] == 'ERROR'
        monkeypatch.setattr(core, 'check_cage', StandIn({2.0: Verdict.CAGED}))
        feed(m, CLOSED, 11)  # the same posture: computed again after the failure
        m.outputs.wait(lambda items: any(i[0] == 'verdict' for i in items))
        assert m.worker.is_alive() and m.diagnostics()[0] == 'OK'
    finally:
        m.stop()
        m.join(5)


def test_waiting_for_every_joint(monitor):
    monitor.start()
    feed(monitor, {JOINTS[0]: 0.1}, 10)
    items = monitor.outputs.wait(lambda items: items)
    assert items[0][:2] == ('unknown', 'UNKNOWN')
    assert items[0][2].startswith(f"waiting for {len(JOINTS) - 1} of the hand's {len(JOINTS)} "
                                  'joints')
    level, message, values = monitor.diagnostics()
    assert (level, message) == ('WARN', f'waiting for {len(JOINTS) - 1} joints')
    assert (
        values['joints_missing'] == str(len(JOINTS) - 1) and values['joint_states_accepted'] == '1'
    )


def test_markers_failing_keep_the_verdict(clock, monkeypatch):
    class Broken(Recorder):

        def markers(self, *a):
            raise ValueError('QhullError')

    monkeypatch.setattr(core, 'check_cage', StandIn({2.0: Verdict.CAGED}))
    m = CageMonitor(config(), Broken(), clock_ns=lambda: clock['ns'])
    m.start()
    try:
        feed(m, CLOSED, 10)
        m.outputs.wait(lambda items: any(i[0] == 'verdict' for i in items))
        deadline = time.monotonic() + 10
        while m.stats().markers_failed != 1:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert (
            m.stats().last_verdict == 'CAGED'
            and 'markers: internal error: ValueError' in m.stats().last_error
        )
    finally:
        m.stop()
        m.join(5)
