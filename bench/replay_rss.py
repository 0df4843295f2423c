"""
Memory over a long replay: the shipped bag played again and again into an in-process cage_node.

    .venv/bin/python bench/replay_rss.py [--loops 50] [--rate 20]
        [--bag test/data/bags/paper_close_open_sqlite3]

Plays ``test/data/bags/paper_close_open_sqlite3`` (105 joint states and 105 object poses, the hand
closing and opening around the 0.020 m cube) ``--loops`` times through
:func:`cage_ros.ros.replay.play` — as ``cage-ros replay`` does — into a ``CageNode`` in this
process (the paper hand, 2 mm voxels, 576 orientations, nominal mode: the tests' fast grid), waits
after each loop until the node has answered the last state, and prints one line per loop: this
process's resident memory (``VmRSS`` of /proc/self/status), the engine's worker processes'
(their ``VmRSS`` summed, and the largest peak, ``parallel.worker_peak_rss``), and the node's
counters.  At the end: the growth from loop 2 (after the warm-up: the pool, the caches, the
allocator's arenas) to the last loop.  A leak of per-message or per-computation state shows as
steady growth; a bounded process levels off.

Topics are private to the run (``/replay_rss_<pid>/…``), DDS stays on this machine, and
``ROS_DOMAIN_ID`` defaults to one of its own (1–100, from the PID).  test/ros/test_replay_memory.py
runs :func:`measure` for a few loops and bounds the growth.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import gc
import os
from pathlib import Path
import sys
import threading
import time

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAG = ROOT / 'test' / 'data' / 'bags' / 'paper_close_open_sqlite3'
#: the tests' fast grid (test/node_harness.py FAST_PARAMS)
NODE_PARAMS = {'voxel_size': 0.002, 'orientation_samples': 576, 'mode': 'nominal'}
MIB = 1024 * 1024


def _safe_dds_env() -> None:
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'OFF':
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


def rss_bytes(pid: int | str = 'self') -> int:
    """Resident memory of a process (bytes), from ``VmRSS`` in /proc/PID/status; 0 if gone."""
    try:
        with open(f'/proc/{pid}/status') as fh:
            for line in fh:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def worker_pids() -> list[int]:
    """Return the PIDs of the engine's worker processes (``parallel``'s pool), if any."""
    from cage_ros.engine import parallel

    with parallel._pool_lock:  # noqa: SLF001 - read-only look at the pool's processes
        pool = parallel._pool  # noqa: SLF001
        procs = list(getattr(pool, '_processes', {}) or {}) if pool is not None else []
    return [int(p) for p in procs]


@dataclass
class LoopSample:
    loop: int                 # 1-based
    rss: int                  # this process, bytes
    workers_rss: int          # the worker processes' current RSS, summed, bytes
    workers: int              # how many worker processes
    workers_peak: int         # the largest worker peak RSS (VmHWM), bytes
    published: int            # messages played in this loop
    accepted: int             # joint states the node accepted so far
    computations: int         # computations (and cache hits) so far
    seconds: float            # wall time of the loop
    objects: int = 0          # objects tracked by Python's garbage collector (after a collection)

    def line(self) -> str:
        return (f'loop {self.loop:3d}: rss {self.rss / MIB:7.1f} MiB, workers {self.workers} '
                f'{self.workers_rss / MIB:7.1f} MiB (peak {self.workers_peak / MIB:6.1f} MiB), '
                f'played {self.published}, accepted {self.accepted}, computed '
                f'{self.computations}, '
                f'objects {self.objects}, {self.seconds:.2f} s')


def _settle(node, timeout: float = 20.0, quiet: float = 0.3) -> None:
    """Wait until the node's counters stop moving (its worker answered the newest state)."""
    def counters():
        s = node.stats()
        return (s.joint_states_accepted, s.computations, s.cache_hits, s.computations_failed)

    deadline = time.monotonic() + timeout
    last, since = counters(), time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.05)
        now = counters()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return


def measure(loops: int = 50, rate: float = 20.0, bag: str | Path = DEFAULT_BAG, on_loop=None,
            on_publish=None, params: dict | None = None) -> list[LoopSample]:
    """
    Replay ``bag`` ``loops`` times into an in-process CageNode; one sample after each loop.

    ``on_loop(sample)`` is called after each loop (e.g. to print it); ``on_publish`` is passed
    to :func:`cage_ros.ros.replay.play` (the test injects a leak through it, to check the check).
    """
    _safe_dds_env()
    from cage_ros.engine import parallel
    from cage_ros.ros import replay
    from cage_ros.ros.node import CageNode
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    name = f'replay_rss_{os.getpid()}'
    joint_topic = f'/{name}/joint_states_in'
    remaps = {'/joint_states': joint_topic, '/cage_node/object_pose': f'/{name}/object_pose'}
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = player = executor = thread = None
    samples: list[LoopSample] = []
    try:
        values = {**NODE_PARAMS, **(params or {})}
        node = CageNode(name, context=context,
                        parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
                        cli_args=['--ros-args', '-r', f'joint_states:={joint_topic}'])
        player = rclpy.create_node(f'{name}_player', context=context)
        executor = MultiThreadedExecutor(num_threads=node.executor_threads(), context=context)
        executor.add_node(node)

        thread = threading.Thread(target=replay.spin_executor, args=(executor, context),
                                  name='replay_rss_executor', daemon=True)
        thread.start()
        parallel.warm_up()
        for k in range(1, loops + 1):
            t0 = time.monotonic()
            stats = replay.play(player, bag, rate=rate, remaps=remaps, wait_for_subscribers=10.0,
                                on_publish=on_publish)
            _settle(node)
            gc.collect()
            pids = worker_pids()
            s = node.stats()
            sample = LoopSample(k, rss_bytes(), sum(rss_bytes(p) for p in pids), len(pids),
                                parallel.worker_peak_rss(), stats.total, s.joint_states_accepted,
                                s.computations + s.cache_hits, time.monotonic() - t0,
                                len(gc.get_objects()))
            samples.append(sample)
            if on_loop is not None:
                on_loop(sample)
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        for n in (node, player):
            if n is not None:
                n.destroy_node()
        rclpy.try_shutdown(context=context)
        if thread is not None:
            thread.join(timeout=5.0)
        parallel.shutdown()
    return samples


def growth(samples: list[LoopSample], start_loop: int = 2) -> tuple[int, int]:
    """
    Return the growth of this process's RSS and of the workers' RSS, bytes.

    ``(growth of this process's RSS, growth of the workers' RSS)`` from ``start_loop`` to the
    last loop, in bytes.
    """
    first = samples[start_loop - 1]
    last = samples[-1]
    return last.rss - first.rss, last.workers_rss - first.workers_rss


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--loops', type=int, default=50,
                        help='how many times to play the bag (default 50)')
    parser.add_argument('--rate', type=float, default=20.0,
                        help='playback speed factor (default 20: a loop of the 10.45 s bag takes '
                             '0.5 s)')
    parser.add_argument('--bag', default=str(DEFAULT_BAG),
                        help='the bag (default: the shipped sqlite3 bag)')
    args = parser.parse_args(argv)
    if args.loops < 2:
        parser.error('--loops must be at least 2')
    print(f'replaying {args.bag} {args.loops} times at {args.rate:g}x into an in-process '
          'cage_node '
          f"({', '.join(f'{k}={v}' for k, v in NODE_PARAMS.items())})", flush=True)
    samples = measure(args.loops, args.rate, args.bag,
                      on_loop=lambda s: print(s.line(), flush=True))
    main_growth, workers_growth = growth(samples)
    played = sum(s.published for s in samples[1:])
    print(f'growth from loop 2 to loop {samples[-1].loop}: this process {main_growth / MIB:+.1f} '
          'MiB, '
          f'workers {workers_growth / MIB:+.1f} MiB, over {played} messages played '
          f'({main_growth / max(1, played):+.0f} bytes per message); '
          f'worker peak {samples[-1].workers_peak / MIB:.1f} MiB')
    return 0


if __name__ == '__main__':  # the engine's worker pool uses forkserver: the guard is required
    sys.exit(main())
