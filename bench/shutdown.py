"""How long an idle ``cage_node`` takes to exit after SIGINT / SIGTERM (issue 15).

Starts the console script ``cage_node`` (paper hand, defaults) as its own process, waits for
its start-up log line and then ``--idle`` seconds more (the engine's worker processes are
up, no joint state has arrived), sends the signal and measures the time until the process
has exited.  Prints one line per run and the median per signal.  Run it with the project's
environment (``source scripts/env.sh``) and a private ``ROS_DOMAIN_ID``:

    ROS_DOMAIN_ID=11 .venv/bin/python bench/shutdown.py --runs 5
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path


def one_run(sig: int, idle: float, timeout: float = 30.0) -> tuple[float, int, str]:
    exe = Path(sys.executable).with_name("cage_node")
    cmd = [str(exe) if exe.exists() else "cage_node"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: list[str] = []
    up = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if "monitoring hand" in line:
                up.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not up.wait(timeout):
            raise RuntimeError("cage_node did not start:\n" + "".join(lines))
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
    return took, proc.returncode, "".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="runs per signal")
    parser.add_argument("--idle", type=float, default=3.0, help="seconds idle before the signal")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for sig in (signal.SIGINT, signal.SIGTERM):
        times = []
        for i in range(args.runs):
            took, code, out = one_run(sig, args.idle)
            times.append(took)
            print(f"{sig.name} run {i + 1}: exited in {took:.3f} s, status {code}", flush=True)
            if "Traceback" in out:
                print(out)
        print(f"{sig.name}: median {statistics.median(times):.3f} s, max {max(times):.3f} s "
              f"over {len(times)} runs", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
