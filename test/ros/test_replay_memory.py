"""
Memory stays bounded over a long replay (a few loops here; bench/replay_rss.py runs many).

The shipped sqlite3 bag is played again and again through cage_ros.ros.replay.play into an
in-process cage_node (bench/replay_rss.py's :func:`measure`).  From loop 2 (after the warm-up)
to the last loop:

* this process's resident memory (VmRSS) grows by less than :data:`RSS_GROWTH_BOUND`, and the
  engine's worker processes' by less than that too;
* the number of objects tracked by Python's garbage collector grows by less than
  :data:`OBJECT_GROWTH_BOUND` — the bounded caches (the node's last 16 results, with their hand
  geometries) fill by a few hundred; a retained joint-state or pose message is 6–7 tracked
  objects, so keeping any per-message state (~200 messages a loop) exceeds the bound within two
  loops.  test_the_check_sees_a_per_message_leak shows that it does.

The engine's evaluation cache (cage_ros.engine.nominal._EVALUATIONS, bounded at 256 MiB by design)
is cleared after each loop: it keeps C-obstacle slices of recent postures and would otherwise fill
for a while as the replay's postures come round, hiding a leak of the same size.
"""

from __future__ import annotations

import faulthandler
import importlib.util
from pathlib import Path
import sys

import pytest

pytest.importorskip('rclpy')

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location('replay_rss', ROOT / 'bench' / 'replay_rss.py')
replay_rss = importlib.util.module_from_spec(_spec)
sys.modules.setdefault('replay_rss', replay_rss)
_spec.loader.exec_module(replay_rss)

MIB = 1024 * 1024
#: generous: a loop of the bag is ~200 messages; steady state grows by well under 2 MiB in all
RSS_GROWTH_BOUND = 30 * MIB
#: the node's result cache (16 results, ~40 objects each) and the samples themselves fill by < 800
OBJECT_GROWTH_BOUND = 1500
LOOPS = 8
RATE = 25.0  # a loop of the 10.45 s bag takes 0.42 s


@pytest.fixture(autouse=True)
def watchdog():
    faulthandler.dump_traceback_later(240.0, exit=True, file=sys.stderr)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def _measure(loops: int, on_publish=None):
    from cage_ros.engine.nominal import clear_cache

    return replay_rss.measure(loops, RATE, on_loop=lambda _s: clear_cache(), on_publish=on_publish)


def _report(samples) -> str:
    return '\n'.join(s.line() for s in samples)


def test_memory_is_bounded_over_a_replay_loop():
    samples = _measure(LOOPS)
    assert all(s.published == 210 for s in samples), _report(samples)
    second, last = samples[1], samples[-1]
    assert last.accepted - second.accepted > 20 * (LOOPS - 2), (
        'the node took too few joint states:\n' + _report(samples)
    )
    rss_growth, workers_growth = replay_rss.growth(samples)
    assert rss_growth < RSS_GROWTH_BOUND, _report(samples)
    assert workers_growth < RSS_GROWTH_BOUND, _report(samples)
    assert last.objects - second.objects < OBJECT_GROWTH_BOUND, _report(samples)
    print(f'\nloop 2 -> {LOOPS}: rss {rss_growth / MIB:+.1f} MiB, workers '
          f'{workers_growth / MIB:+.1f} MiB, '
          f'objects {last.objects - second.objects:+d}, {last.accepted - second.accepted} joint '
          'states accepted')


def test_the_check_sees_a_per_message_leak():
    """
    With every played message kept, the object count crosses the bound.

    The same measurement with every played message kept (what `self._seen.append(msg)` in an
    intake callback would do): the object count crosses the bound.
    """
    kept = []
    samples = _measure(4, on_publish=lambda _topic, msg: kept.append(msg))
    assert len(kept) == 4 * 210
    assert samples[-1].objects - samples[1].objects > OBJECT_GROWTH_BOUND, _report(samples)
