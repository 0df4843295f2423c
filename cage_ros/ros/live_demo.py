"""
The live part of ``make demo``: ``cage_node`` beside a recorded hand.

:func:`run_live_demo` starts ``cage_node`` as its own process (the paper's hand, the
0.020 m cube at (0, 0, 0.015) m), replays the demo bag into it (the hand closing around
the cube, the tracker reporting it above the fingertips and back, the hand opening), prints
each verdict change as it arrives, and exits by itself once the verdict for the bag's
final posture is in.  DDS stays on this machine; without ROS_DOMAIN_ID set, the demo
uses a private domain.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time

REPO = Path(__file__).resolve().parents[2]
#: the bag that scripts/make_bags.py writes
DEMO_BAG = REPO / 'test' / 'data' / 'bags' / 'paper_close_open_mcap'
NODE_PARAMS = {
    'hand': 'paper',
    'object_type': 'box',
    'object_dimensions': '[0.02, 0.02, 0.02]',
    'object_position': '[0.0, 0.0, 0.015]',
}
VERDICT_TOPIC = '/cage_node/verdict'


def live_demo_available(bag: Path | str = DEMO_BAG) -> tuple[bool, str]:
    """Return ``(True, '')`` if rclpy, the interfaces and the demo bag are there, else why not."""
    try:
        import cage_ros_interfaces.msg  # noqa: F401
        import rclpy  # noqa: F401
    except ImportError as exc:
        return (
            False,
            f'ROS 2 is not available ({exc}); run `make setup` and `source scripts/env.sh`',
        )
    if not (Path(bag) / 'metadata.yaml').is_file():
        return False, f'the demo bag {bag} is missing; write it with `python scripts/make_bags.py`'
    return True, ''


def _node_command(extra_params: dict | None = None) -> list[str]:
    params = {**NODE_PARAMS, **(extra_params or {})}
    cmd = [sys.executable, '-m', 'cage_ros.ros.node', '--ros-args']
    for name, value in params.items():
        cmd += ['-p', f'{name}:={value}']
    return cmd


def _stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
    return proc.returncode


def run_live_demo(bag: Path | str = DEMO_BAG, rate: float = 1.0, out=None,
                  node_params: dict | None = None, timeout: float = 60.0) -> int:
    """
    Run the live demo.

    Returns 0 when the verdict turned from ESCAPES to CAGED as the hand closed.
    """
    from .ros_convert import stamp_to_ns, verdict_name

    out = out or sys.stdout
    ok, why = live_demo_available(bag)
    if not ok:
        print(f'live node demo skipped: {why}', file=out)
        return 1
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))

    from cage_ros_interfaces.msg import CageVerdict
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from . import replay
    from .node import LATEST_STATE_QOS

    say_lock = threading.Lock()

    def say(text: str) -> None:
        with say_lock:
            print(text, file=out, flush=True)

    say(f'== live node: cage_node (paper hand, 0.020 m cube), replaying {Path(bag).name} '
        f"(ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']})")
    log = tempfile.TemporaryFile(mode='w+')
    proc = subprocess.Popen(_node_command(node_params), stdout=log, stderr=subprocess.STDOUT,
                            env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('cage_demo', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name='cage_demo_spin', daemon=True)

    cond = threading.Condition()
    published: dict[int, float] = {}     # joint-state stamp (ns) -> wall time it was published
    state = {'first_stamp': None, 'final_run_start': None, 'last_positions': None,
             'verdicts': [], 'changes': [], 'latencies': []}

    def on_verdict(msg: CageVerdict) -> None:
        now = time.monotonic()
        stamp = stamp_to_ns(msg.header.stamp)
        with cond:
            sent = published.get(stamp)
            if sent is not None:
                state['latencies'].append(now - sent)
            state['verdicts'].append((stamp, msg.verdict))
            previous = state['changes'][-1] if state['changes'] else None
            if previous is None or previous != msg.verdict:
                state['changes'].append(msg.verdict)
                first = state['first_stamp']
                when = (
                    f't={(stamp - first) / 1e9:5.2f} s' if first and stamp >= first else 't=  -   '
                )
                extra = (f'free components {msg.free_components}, computed in '
                         f'{msg.compute_time:.2f} s'
                         if msg.verdict != CageVerdict.UNKNOWN else msg.detail)
                say(f'  {when}  {verdict_name(msg.verdict):<12} {extra}')
            cond.notify_all()

    def on_publish(topic: str, msg) -> None:
        if not topic.endswith('joint_states'):
            return
        stamp = stamp_to_ns(msg.header.stamp)
        positions = tuple(msg.position)
        with cond:
            published[stamp] = time.monotonic()
            if state['first_stamp'] is None:
                state['first_stamp'] = stamp
            if positions != state['last_positions']:
                state['final_run_start'] = stamp
                state['last_positions'] = positions

    node.create_subscription(CageVerdict, VERDICT_TOPIC, on_verdict, LATEST_STATE_QOS)
    spinner.start()
    status = 1
    try:
        with cond:
            if not cond.wait_for(lambda: state['verdicts'] or proc.poll() is not None,
                                 timeout=30.0) \
                    or proc.poll() is not None:
                raise RuntimeError('cage_node did not come up (no verdict within 30 s)')
        replay.play(node, bag, rate=rate, wait_for_subscribers=10.0, on_publish=on_publish)
        with cond:
            done = cond.wait_for(
                lambda: any(s >= state['final_run_start'] for s, _ in state['verdicts']),
                timeout=timeout)
        if not done:
            raise RuntimeError(f"no verdict for the bag's final posture within {timeout:g} s")
        changes = [verdict_name(v) for v in state['changes']]
        lat = sorted(state['latencies'])
        say(f"verdict changes: {' -> '.join(changes)}")
        if lat:
            say(f'verdict latency (joint state published -> verdict received): median '
                f'{lat[len(lat) // 2]:.2f} s, max {lat[-1]:.2f} s over {len(lat)} verdicts')
        names = [c for c in changes if c != 'UNKNOWN']
        turned = any(a == 'ESCAPES' and b == 'CAGED' for a, b in zip(names, names[1:]))
        status = 0 if turned else 1
        if not turned:
            say('unexpected: the verdict never turned from ESCAPES to CAGED')
    except (RuntimeError, replay.BagError) as exc:
        say(f'live node demo failed: {exc}')
    except KeyboardInterrupt:
        say('interrupted')
        status = 130
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        code = _stop_process(proc)
        if status != 0 or code not in (0, -signal.SIGINT):
            log.seek(0)
            tail = log.read()[-3000:]
            say(f'cage_node exit status {code}; its log:\n{tail}')
        log.close()
    return status
