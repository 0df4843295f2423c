"""
``cage-ros pose NAME`` and ``cage-ros verdict``: the two topics a new user needs first.

* ``cage-ros pose paper-closed`` publishes a ready ``sensor_msgs/JointState`` of the paper
  hand (all 32 joints) on ``joint_states`` — what ``joint_state_publisher`` or a robot
  would send — so that ``cage_node`` has a posture to judge.  ``--yaml`` prints the message
  instead, in the YAML that ``ros2 topic pub`` takes.
* ``cage-ros verdict`` prints the node's latest verdict (``/cage_node/verdict``) as YAML,
  subscribing as the node publishes it: reliable and **transient local**, so the latched
  verdict arrives at once, as ``ros2 topic echo --once --qos-durability transient_local
  --qos-reliability reliable /cage_node/verdict`` would show it.

Exit status: 0 done, 2 bad arguments, 4 no subscriber / no verdict within ``--timeout``,
130 interrupted.
"""

from __future__ import annotations

import math
import os
import sys
import time

from ..engine.errors import CageError

#: the named postures of the paper hand: joint → position (rad), from its URDF defaults
#: (the paper's 50/40/40/40 degrees) scaled by this factor
POSTURES = {'paper-closed': 1.0, 'paper-half': 0.5, 'paper-open': 0.0}
DEFAULT_JOINT_STATES = '/joint_states'
DEFAULT_VERDICT = '/cage_node/verdict'


class TopicError(CageError):
    """No subscriber or no message within the timeout."""


def posture(name: str) -> dict[str, float]:
    """Return the joint positions (rad, URDF order) of the named one of :data:`POSTURES`."""
    from ..model.hand import Hand

    if name not in POSTURES:
        raise ValueError(f"unknown posture {name!r}; the postures are: {', '.join(POSTURES)}")
    hand = Hand.paper()
    scale = POSTURES[name]
    return {j: scale * q for j, q in hand.default_positions().items()}


def joint_state_yaml(positions: dict[str, float]) -> str:
    """Return the JointState as one line of YAML flow syntax (``ros2 topic pub``'s argument)."""
    names = ', '.join(positions)
    values = ', '.join(repr(float(v)) for v in positions.values())
    return f'{{name: [{names}], position: [{values}]}}'


def publish_posture(positions: dict[str, float], topic: str = DEFAULT_JOINT_STATES,
                    rate: float = 10.0, duration: float = 1.0, wait: float = 10.0,
                    log=None) -> int:
    """
    Publish ``positions`` as a JointState on ``topic`` at ``rate``.

    Publish ``positions`` as a JointState on ``topic`` (reliable, depth 10, as
    joint_state_publisher does) every ``1/rate`` s, ``duration * rate`` times (at least once;
    ``duration`` 0: until interrupted),
    after waiting up to ``wait`` s for a subscriber.  Stamps are the current time.  Returns
    the number of messages sent; raises :class:`TopicError` when nobody subscribes.
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    log = log or (lambda text: None)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'cage_ros_pose_{os.getpid()}', context=context)
    try:
        pub = node.create_publisher(JointState, topic,
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + wait
        while pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise TopicError(f'no subscriber on {topic} within {wait:g} s (is cage_node '
                                 'running, '
                                 'in the same ROS_DOMAIN_ID?)')
            time.sleep(0.05)
        log(f'publishing {len(positions)} joint positions on {topic} '
            + (f'for {duration:g} s' if duration > 0 else 'until interrupted (Ctrl-C)'))
        msg = JointState(name=list(positions), position=[float(v) for v in positions.values()])
        count = max(1, round(duration * rate)) if duration > 0 else None  # None: until interrupted
        sent = 0
        while True:
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
            sent += 1
            if count is not None and sent >= count:
                break
            time.sleep(1.0 / rate)
        time.sleep(0.2)  # let the last (reliable) message be delivered before the node goes
        return sent
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def wait_verdicts(topic: str = DEFAULT_VERDICT, count: int = 1, timeout: float = 10.0,
                  on_message=None):
    """
    Receive ``count`` CageVerdict messages of ``topic``.

    Receive ``count`` messages (0: until interrupted) of ``topic`` (a CageVerdict) with the
    node's latest-state QoS; calls ``on_message(msg)`` for each.  Raises :class:`TopicError`
    when none arrives within ``timeout`` s.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cage_ros_interfaces.msg import CageVerdict

    from .node import LATEST_STATE_QOS

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'cage_ros_verdict_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got = []

    def take(msg):
        got.append(msg)
        if on_message is not None:
            on_message(msg)

    try:
        node.create_subscription(CageVerdict, topic, take, LATEST_STATE_QOS)
        deadline = time.monotonic() + timeout
        while count == 0 or len(got) < count:
            if not got and time.monotonic() > deadline:
                raise TopicError(f'no verdict on {topic} within {timeout:g} s (is cage_node '
                                 'running, '
                                 'in the same ROS_DOMAIN_ID?)')
            executor.spin_once(timeout_sec=0.1)
        return got
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def verdict_yaml(msg) -> str:
    """Return a CageVerdict as YAML, with the verdict's name beside its number."""
    from .call_cli import message_to_yaml
    from .ros_convert import verdict_name

    text = message_to_yaml(msg)
    return text.replace(f'\nverdict: {msg.verdict}\n',
                        f'\nverdict: {msg.verdict}  # {verdict_name(msg.verdict)}\n', 1)


# ----------------------------------------------------------------------------- the commands


def add_parsers(subparsers) -> None:
    """
    Register ``cage-ros pose`` and ``cage-ros verdict``.

    (from :func:`cage_ros.tools.cli.build_parser`).
    """
    p = subparsers.add_parser(
        'pose', help='publish a posture of the paper hand on joint_states',
        description='Publish a ready sensor_msgs/JointState of the paper hand (all 32 joints) on '
                    "joint_states, reliable, stamped now. paper-closed: the paper's 50/40/40/40 "
                    'deg '
                    '(cages the 0.020 m cube); paper-half: half of it; paper-open: all 0.')
    p.add_argument('name', choices=list(POSTURES), help='the posture')
    p.add_argument('--topic', default=DEFAULT_JOINT_STATES, help=f'default {DEFAULT_JOINT_STATES}')
    p.add_argument('--rate', type=float, default=10.0, help='messages per second (default 10)')
    p.add_argument('--duration', type=float, default=1.0,
                   help='seconds to publish (default 1; 0: until Ctrl-C, like '
                        'joint_state_publisher)')
    p.add_argument('--wait', type=float, default=10.0,
                   help='seconds to wait for a subscriber (default 10)')
    p.add_argument('--yaml', action='store_true',
                   help='print the message as YAML for `ros2 topic pub` instead of publishing it')
    p.set_defaults(func=cmd_pose)
    p = subparsers.add_parser(
        'verdict', help="print cage_node's latest verdict (reliable, transient local)",
        description='Print the latest CageVerdict as YAML. The node publishes it reliable + '
                    'transient '
                    'local (depth 1), and this subscribes the same way, so the latched verdict '
                    'arrives at '
                    'once (with ros2: ros2 topic echo --once --qos-durability transient_local '
                    '--qos-reliability reliable /cage_node/verdict).')
    p.add_argument('topic', nargs='?', default=DEFAULT_VERDICT, help=f'default {DEFAULT_VERDICT}')
    p.add_argument('--follow', action='store_true',
                   help='keep printing each new verdict until Ctrl-C')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='seconds to wait for a verdict (default 10)')
    p.set_defaults(func=cmd_verdict)


def cmd_pose(args) -> int:
    from .replay import ensure_local_dds

    positions = posture(args.name)
    if args.yaml:
        print(joint_state_yaml(positions))
        return 0
    for flag, value, ok in (('--rate', args.rate, args.rate > 0),
                            ('--duration', args.duration, args.duration >= 0),
                            ('--wait', args.wait, args.wait >= 0)):
        if not (math.isfinite(value) and ok):
            print(f'cage-ros pose: error: {flag} must be a finite number '
                  f"{'> 0' if flag == '--rate' else '>= 0'}, got {value}", file=sys.stderr)
            return 2
    ensure_local_dds()
    try:
        sent = publish_posture(positions, args.topic, args.rate, args.duration, args.wait,
                               log=lambda text: print(text, file=sys.stderr))
    except TopicError as exc:
        print(f'cage-ros pose: error: {exc}', file=sys.stderr)
        return 4
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    print(f'published {args.name} ({len(positions)} joints) on {args.topic}: {sent} messages')
    return 0


def cmd_verdict(args) -> int:
    from .replay import ensure_local_dds

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        print('cage-ros verdict: error: --timeout must be a finite number > 0, got '
              f'{args.timeout}',
              file=sys.stderr)
        return 2
    ensure_local_dds()

    def show(msg):
        sys.stdout.write(verdict_yaml(msg) + '---\n')
        sys.stdout.flush()

    try:
        wait_verdicts(args.topic, 0 if args.follow else 1, args.timeout, on_message=show)
    except TopicError as exc:
        print(f'cage-ros verdict: error: {exc}', file=sys.stderr)
        return 4
    except KeyboardInterrupt:
        return 0 if args.follow else 130
    return 0
