"""
cage_node under load.

Joint_states at 1 kHz for a few seconds while four clients call ~/check_cage back to back.

Every call is answered, or refused as busy, within its timeout; answers about the latest
state use a state at least as new as the newest one accepted before the call; the monitor's
verdict follows the newest state once the flood ends; nothing queues without bound (calls in
flight never exceed ``max_queued_queries``, the intake stops as soon as the flood does).
"""

from __future__ import annotations

import threading
import time

from node_harness import Cage, CLOSED, graph, OPEN, wait_until, watchdog  # noqa: F401 (autouse)
import pytest

pytest.importorskip('rclpy')
from cage_ros.ros.ros_convert import stamp_to_ns  # noqa: E402, I100
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402
from cage_ros_interfaces.srv import CheckCage  # noqa: E402

RATE_HZ = 1000.0
DURATION_S = 3.0
CLIENTS = 4
CALL_TIMEOUT_S = 30.0
MAX_QUEUED = 3  # fewer than the clients: some calls must be refused as busy


@pytest.fixture
def cage():
    with graph() as g:
        helper = g.helper('load_helper')
        c = Cage(g, helper, 'cage_load', max_queued_queries=MAX_QUEUED, max_concurrent_queries=2)
        try:
            yield c
        finally:
            c.close()


class Caller(threading.Thread):
    """One client calling back to back until told to stop; records every outcome."""

    def __init__(self, cage: Cage, k: int, stop: threading.Event):
        super().__init__(name=f'load_client_{k}', daemon=True)
        self.cage, self.k, self.stop = cage, k, stop
        self.client = cage.helper.create_client(CheckCage, f'/{cage.name}/check_cage')
        self.outcomes: list[tuple[str, float, str]] = []  # (kind, latency s, message)
        self.stale: list[str] = []
        self.error: str | None = None

    def make_request(self, i: int):
        c = self.cage
        if self.k < 2:  # the latest state
            return c.request(), True
        posture = OPEN if self.k == 2 else CLOSED
        # a new what-if posture each call (no cache): nearly open / nearly closed
        return c.request(joints={j: q * (1.0 - 1e-4 * i) for j, q in posture.items()},
                         orientation_samples=72 if self.k == 3 else 0), False

    def run(self):
        try:
            assert self.client.wait_for_service(timeout_sec=10), 'service not found'
            i = 0
            while not self.stop.is_set():
                req, latest = self.make_request(i)
                i += 1
                newest_before = self.cage.node.latest_stamp_ns()
                done = threading.Event()
                t0 = time.monotonic()
                future = self.client.call_async(req)
                future.add_done_callback(lambda _f: done.set())
                if not done.wait(CALL_TIMEOUT_S):
                    self.outcomes.append(('timeout', time.monotonic() - t0, ''))
                    continue
                r = future.result()
                latency = time.monotonic() - t0
                if r.success:
                    self.outcomes.append(('answered', latency, ''))
                    if latest and stamp_to_ns(r.verdict.header.stamp) < newest_before:
                        self.stale.append('answer for stamp '
                                          f'{stamp_to_ns(r.verdict.header.stamp)} older '
                                          f'than the newest state {newest_before} accepted before '
                                          'the call')
                elif r.message.startswith('busy'):
                    self.outcomes.append(('busy', latency, r.message))
                    time.sleep(0.005)  # a client that is told "busy" tries again soon
                else:
                    self.outcomes.append(('refused', latency, r.message))
        except Exception as exc:  # reported by the test
            self.error = repr(exc)


def test_flood_and_concurrent_clients(cage):
    c = cage
    warm = c.verdict_for(c.publish(CLOSED), timeout=30)  # also starts the engine's worker pool
    assert warm.verdict == CageVerdict.CAGED
    compute = warm.compute_time
    n0 = c.node.stats()

    stop = threading.Event()
    callers = [Caller(c, k, stop) for k in range(CLIENTS)]
    for caller in callers:
        caller.start()
    in_flight_seen = []
    n = int(RATE_HZ * DURATION_S)
    t0 = time.monotonic()
    last_stamp = None
    for i in range(n):
        scale = 0.5 if i == n - 1 else (1e-4 * (i + 1) / n if i % 2 == 0 else 1.0 - 1e-2 * i / n)
        last_stamp = c.publish({j: scale * q for j, q in CLOSED.items()})
        if i % 50 == 0:
            in_flight_seen.append(c.node.stats().queries_in_flight)
        pause = t0 + (i + 1) / RATE_HZ - time.monotonic()
        if pause > 0:
            time.sleep(pause)  # pacing the publisher, not synchronisation
    t_end = time.monotonic()
    sent_rate = n / (t_end - t0)
    accepted_at_end = c.node.stats().joint_states_accepted
    stop.set()
    for caller in callers:
        caller.join(CALL_TIMEOUT_S + 5)
        assert not caller.is_alive(), f'{caller.name} is stuck'

    # the monitor follows the newest state: the last (half-closed) posture's verdict arrives
    final = c.verdict_for(last_stamp, timeout=10 + 5 * compute)
    latency = time.monotonic() - t_end
    assert final.verdict == CageVerdict.ESCAPES, 'the half-closed hand lets the cube out'

    errors = [f'{cl.name}: {cl.error}' for cl in callers if cl.error]
    assert not errors, errors
    outcomes = [o for cl in callers for o in cl.outcomes]
    kinds = {k: sum(1 for o in outcomes if o[0] == k) for k in ('answered', 'busy', 'refused',
                                                                'timeout')}
    assert kinds['timeout'] == 0, f'calls not answered within {CALL_TIMEOUT_S} s: {kinds}'
    assert kinds['refused'] == 0, [o for o in outcomes if o[0] == 'refused'][:3]
    assert kinds['answered'] >= CLIENTS, f'too few calls answered: {kinds}'
    for cl in callers:
        assert any(o[0] == 'answered' for o in cl.outcomes), f'{cl.name} never got an answer'
    stale = [s for cl in callers for s in cl.stale]
    assert not stale, stale[:3]
    # bounded queues: never more calls in flight than accepted, none left over
    assert max(in_flight_seen) <= MAX_QUEUED
    wait_until(lambda: c.node.stats().queries_in_flight == 0, 10, 'no call in flight')
    stats = c.node.stats()
    computed = stats.computations - n0.computations
    assert computed < n / 20, f'{computed} monitor computations for {n} states: a backlog'
    # the intake has no backlog either: it stops taking states as soon as the flood stops
    time.sleep(0.5)
    late = c.node.stats().joint_states_accepted - accepted_at_end
    assert late <= 10, f'{late} states were still taken in after the flood: a queue'
    assert stats.internal_errors == 0
    worst = max(o[1] for o in outcomes)
    print(f'\nload: {n} joint states at {sent_rate:.0f} Hz '
          f'({stats.joint_states_accepted - n0.joint_states_accepted} '
          f"accepted), {CLIENTS} clients: {kinds['answered']} calls answered, {kinds['busy']} "
          'refused as busy, '
          f'slowest {worst:.2f} s; {computed} monitor computations; final verdict {latency:.2f} s '
          'after '
          f'the flood')
