"""
How long an idle ``cage_node`` takes to exit after SIGINT / SIGTERM (issue 15).

Starts the console script ``cage_node`` (paper hand, defaults) as its own process, waits for
its start-up log line and then ``--idle`` seconds more (the engine's worker processes are
up, no joint state has arrived), sends the signal and measures the time until the process
has exited.  Prints one line per run and the median per signal.  Run it with the project's
environment (``source scripts/env.sh``) and a private ``ROS_DOMAIN_ID``:

    ROS_DOMAIN_ID=11 .venv/bin/python bench/shutdown.py --runs 5
    # against another version, alternating runs (compare the ratio, the load changes):
    mkdir -p /tmp/old && git archive main cage_ros | tar -x -C /tmp/old
    ROS_DOMAIN_ID=11 .venv/bin/python bench/shutdown.py --runs 5 --compare /tmp/old
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import statistics
import subprocess
import sys
import threading
import time


def node_command(source: str | None = None) -> list[str]:
    """
    Return the console script ``cage_node``, or the node of another source tree.

    (``source``: a folder holding a ``cage_ros`` package, e.g. an older version to compare with).
    """
    if source:
        return [sys.executable, '-c', f'import sys; sys.path.insert(0, {source!r}); '
                'import cage_ros.ros.node as n; assert n.__file__.startswith(sys.path[0]), '
                'n.__file__; '
                'sys.exit(n.main())']
    exe = Path(sys.executable).with_name('cage_node')
    return [str(exe) if exe.exists() else 'cage_node']


def one_run(sig: int, idle: float, timeout: float = 30.0,
            source: str | None = None) -> tuple[float, int, str]:
    cmd = node_command(source)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: list[str] = []
    up = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if 'monitoring hand' in line:
                up.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not up.wait(timeout):
            raise RuntimeError('cage_node did not start:\n' + ''.join(lines))
        time.sleep(idle)
        t0 = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=timeout)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reader.join(timeout=5)
    return took, proc.returncode, ''.join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=5, help='runs per signal')
    parser.add_argument('--idle', type=float, default=3.0, help='seconds idle before the signal')
    parser.add_argument('--compare', metavar='DIR',
                        help='also run the node of the cage_ros package in DIR (e.g. `git archive '
                             'main '
                             'cage_ros | tar -x -C DIR`), alternating with this one')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    sources = {'this': None, **({'compare': args.compare} if args.compare else {})}
    for sig in (signal.SIGINT, signal.SIGTERM):
        times: dict[str, list[float]] = {k: [] for k in sources}
        for i in range(args.runs):
            for label, source in sources.items():  # alternating: both see the same load
                took, code, out = one_run(sig, args.idle, source=source)
                times[label].append(took)
                print(f'{sig.name} run {i + 1} ({label}): exited in {took:.3f} s, status {code}',
                      flush=True)
                if 'Traceback' in out:
                    print(out)
        for label, t in times.items():
            print(f'{sig.name} ({label}): median {statistics.median(t):.3f} s, max {max(t):.3f} s '
                  f'over {len(t)} runs', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
