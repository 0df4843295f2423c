"""
Node latency: joint_states at 100 Hz from a hand that closes and opens, into cage_node.

Starts ``cage_node`` as its own process (paper hand, 0.020 m cube, 0.001 m voxels, 4608
orientations, certified mode), publishes the paper hand's posture scaled from open to closed and
back at 100 Hz for ``DURATION_S`` seconds with ``header.stamp`` = the wall clock at publication,
and records when each verdict arrives.  Latency = arrival − the stamp of the joint state it
answers.  Printed: median and p95 latency of the first verdict for each state, the verdicts, how
many were refined afterwards (an UNCERTAIN first answer refined when no newer state came), and
whether the verdict for the last state arrived (no backlog: the node takes the newest state).
"""

from __future__ import annotations

import os
from pathlib import Path
import statistics
import subprocess
import sys
import time

DURATION_S = 12.0
RATE_HZ = 100.0


def measure(orientations: int = 4608, voxel: float = 0.001, mode: str = 'certified') -> dict:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    from cage_ros.model.hand import Hand
    from cage_ros_interfaces.msg import CageVerdict
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
    from sensor_msgs.msg import JointState

    exe = Path(sys.executable).with_name('cage_node')
    cmd = [str(exe) if exe.exists() else 'cage_node', '--ros-args', '-p', f'voxel_size:={voxel}',
           '-p', f'orientation_samples:={orientations}', '-p', f'mode:={mode}']
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node('cage_latency_bench')
    arrivals: list[tuple[int, float, int]] = []
    latched = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(
        CageVerdict,
        '/cage_node/verdict',
        lambda m: arrivals.append(
            (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, time.time(), m.verdict)
        ),
        latched,
    )
    pub = node.create_publisher(JointState, '/joint_states', 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    hand = Hand.paper()
    closed = hand.default_positions()
    names = list(hand.joint_names)
    try:
        t_wait = time.time() + 30
        while not arrivals and time.time() < t_wait:  # up when its latched verdict arrives
            ex.spin_once(timeout_sec=0.1)
        sent: list[int] = []
        t0 = time.time()
        n = int(DURATION_S * RATE_HZ)
        for i in range(n):
            phase = (i / n) * 2.0
            scale = phase if phase <= 1.0 else 2.0 - phase  # open → closed → open
            msg = JointState(name=names, position=[scale * closed[j] for j in names])
            now = time.time()
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            pub.publish(msg)
            sent.append(stamp)
            due = t0 + (i + 1) / RATE_HZ
            while time.time() < due:
                ex.spin_once(timeout_sec=max(0.0, due - time.time()))
        t_end = time.time() + 60
        while time.time() < t_end and not any(a[0] == sent[-1] for a in arrivals):
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    sent_set = set(sent)
    names = {0: 'UNKNOWN', 1: 'CAGED', 2: 'ESCAPES', 3: 'UNCERTAIN', 4: 'IN_COLLISION'}
    first: dict[int, tuple[float, int]] = {}
    final: dict[int, tuple[float, int]] = {}
    for stamp, arr, verdict in arrivals:
        if stamp in sent_set:
            first.setdefault(stamp, (arr, verdict))
            final[stamp] = (arr, verdict)
    lat = sorted(a - s / 1e9 for s, (a, _) in first.items())
    refined = sorted(final[s][0] - s / 1e9 for s in final if final[s][0] != first[s][0])
    counts: dict[str, int] = {}
    for _, v in first.values():
        counts[names.get(v, str(v))] = counts.get(names.get(v, str(v)), 0) + 1
    out = {'sent': len(sent), 'verdicts': len(lat),
           'median_s': statistics.median(lat) if lat else None,
           'p95_s': lat[int(0.95 * (len(lat) - 1))] if lat else None,
           'first_verdicts': counts,
           'refined': len(refined),
           'refined_median_s': statistics.median(refined) if refined else None,
           'last_answered': sent[-1] in first if sent else False}
    print(f'\nNode latency ({orientations} orientations, {voxel:g} m, {mode}; joint_states at '
          f'{RATE_HZ:.0f} Hz for {DURATION_S:.0f} s, hand closing and opening)')
    print(f"  states sent {out['sent']}, states answered {out['verdicts']} (the node skips states "
          f'that arrive while it computes: it always takes the newest)')
    print(f"  first verdict per state: median latency {_s(out['median_s'])}, p95 "
          f"{_s(out['p95_s'])}; "
          f"verdicts {', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}")
    tail = (
        ''
        if not refined
        else f", median latency of the refined verdict {_s(out['refined_median_s'])}"
    )
    print(f"  refined afterwards (UNCERTAIN first, no newer state came): {out['refined']}{tail}")
    print('  verdict for the last state: '
          f"{'yes' if out['last_answered'] else 'NO (backlog or lost)'}")
    return out


def _s(x) -> str:
    return '-' if x is None else f'{x:.3f} s'


if __name__ == '__main__':
    measure(*(int(a) if i == 0 else float(a) if i == 1 else a for i, a in enumerate(sys.argv[1:])))
