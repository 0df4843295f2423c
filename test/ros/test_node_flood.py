"""
joint_states at about 1 kHz: the verdict follows the newest state, with no backlog.

The intake only merges positions; the monitor worker takes the newest state whenever it is
free.  So while the hand flips between open and closed a thousand times a second, the node
computes a handful of states (never a queue of them), keeps accepting messages during each
computation, answers the service, and — once the flood stops — publishes the verdict for
the very last message within about one computation.
"""

from __future__ import annotations

import time

from node_harness import Cage, CLOSED, graph, OPEN, wait_until, watchdog  # noqa: F401 (autouse)
import pytest

pytest.importorskip('rclpy')
from cage_ros.ros.ros_convert import stamp_to_ns  # noqa: E402, I100
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402

RATE_HZ = 1000.0
DURATION_S = 2.0


@pytest.fixture
def cage():
    with graph() as g:
        helper = g.helper('flood_helper')
        c = Cage(g, helper, 'cage_flood')
        try:
            yield c
        finally:
            c.close()


def test_flood_verdict_follows_newest_state_without_backlog(cage):
    c = cage
    warm = c.verdict_for(c.publish(CLOSED), timeout=30)  # also starts the engine's worker pool
    assert warm.verdict == CageVerdict.CAGED
    compute = warm.compute_time
    n0 = c.node.stats()

    # the flood: alternate open / closed at ~1 kHz, finish on a distinct posture (half-closed)
    n = int(RATE_HZ * DURATION_S)
    accepted_during = []
    answer = None
    t0 = time.monotonic()
    last_stamp = None
    for i in range(n):
        # every posture is new (no answer can be reused): nearly open / nearly closed
        scale = 0.5 if i == n - 1 else (1e-4 * (i + 1) / n if i % 2 == 0 else 1.0 - 1e-2 * i / n)
        posture = {j: scale * q for j, q in CLOSED.items()}
        last_stamp = c.publish(posture)
        if i == n // 2:
            # the service is served in the middle of the flood
            answer = c.client.call_async(c.request(joints=OPEN))
        if i % 100 == 0:
            accepted_during.append(c.node.stats().joint_states_accepted)
        due = t0 + (i + 1) / RATE_HZ
        pause = due - time.monotonic()
        if pause > 0:
            time.sleep(pause)  # pacing the publisher, not synchronisation
    t_end = time.monotonic()
    sent_rate = n / (t_end - t0)

    final = c.verdict_for(last_stamp, timeout=10 + 5 * compute)
    latency = time.monotonic() - t_end
    stats = c.node.stats()
    computed = stats.computations - n0.computations
    assert stats.cache_hits == n0.cache_hits, 'every posture of the flood is new'
    accepted = stats.joint_states_accepted - n0.joint_states_accepted

    assert final.verdict == CageVerdict.ESCAPES, 'the last (half-closed) posture lets the cube out'
    assert stamp_to_ns(final.header.stamp) == last_stamp
    # joint_states is best effort with a short queue: under a flood the middleware drops what
    # the executor cannot take in time (the newest state is what matters); how many it takes
    # in depends on the machine's load, so it is printed, not asserted (see the benchmark)
    assert accepted > 0
    # no backlog: a few computations for thousands of states, the last within ~2 computations
    assert computed <= (t_end - t0 + latency) / max(compute * 0.5, 0.05) + 3, (
        f'{computed} computations for {accepted} states in {t_end - t0:.1f} s: a backlog')
    assert computed < n / 20, f'{computed} computations for {n} states sent: a backlog'
    assert latency < 2 * compute + 3.0, (
        f"the newest state's verdict came {latency:.2f} s after the flood"
    )
    # intake was never blocked by a computation: the accepted count rose steadily
    steps = [b - a for a, b in zip(accepted_during, accepted_during[1:])]
    assert min(steps) > 0, f'intake stalled during the flood: accepted counts {accepted_during}'
    wait_until(answer.done, 30, 'the service call made during the flood')
    assert answer.result().success and answer.result().verdict.verdict == CageVerdict.ESCAPES
    # once idle, nothing more is computed (the worker does not replay stale states)
    time.sleep(0.5)  # a quiet period: nothing may happen in it
    assert c.node.stats().computations == stats.computations
    print(f'\nflood: {n} joint states at {sent_rate:.0f} Hz, {accepted} accepted, {computed} '
          'computed, '
          f'final verdict {latency:.2f} s after the last message (compute {compute:.2f} s)')
