"""
cage_node takes its hand from the robot_description topic.

cage_node takes its hand from the robot_description topic (std_msgs/String, reliable, transient
local, as robot_state_publisher publishes it): a description published before the node starts
arrives, a new one rebuilds the hand, a bad one is refused on /diagnostics and the old hand kept;
joint_states must then carry the description's joint names.
"""

from __future__ import annotations

from pathlib import Path

from node_harness import (  # noqa: F401
    diagnostics_values,
    FAST_PARAMS,
    joint_state,
    wait_until,
    watchdog,
)
import pytest

pytest.importorskip('rclpy')
from cage_ros.model.description import expand_xacro  # noqa: E402, I100
from cage_ros.model.packages import PackageResolver  # noqa: E402
from cage_ros.ros.node import CageNode, ROBOT_DESCRIPTION_QOS  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

PKG = Path(__file__).resolve().parents[1] / 'data' / 'xacro_test_hand'


def description(prefix: str) -> str:
    resolver = PackageResolver({'xacro_test_hand': str(PKG)}, ament_prefix_path='',
                               ros_package_path='')
    return expand_xacro(PKG / 'urdf' / 'hand.urdf.xacro', {'prefix': prefix}, resolver)


def test_robot_description_topic(g, helper):
    name = 'cage_rd'
    topic, joints_topic = f'/{name}/robot_description', f'/{name}/joint_states_in'
    pub = helper.create_publisher(String, topic, ROBOT_DESCRIPTION_QOS)
    pub.publish(String(data=description('r_')))  # before the node exists: transient local keeps it
    params = {**FAST_PARAMS, 'subscribe_robot_description': True,
              'packages': f'xacro_test_hand={PKG}',
              'object_type': 'sphere', 'object_dimensions': [0.004],
              'object_position': [0.0, 0.0, 0.01]}
    node = g.add(CageNode(name, context=g.context,
                          parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
                          cli_args=['--ros-args', '-r', f'robot_description:={topic}',
                                    '-r', f'joint_states:={joints_topic}']))
    js_pub = helper.create_publisher(JointState, joints_topic,
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                                durability=DurabilityPolicy.VOLATILE))
    try:
        # (rclpy stores the parameter right after the node's validation built the configuration)
        wait_until(lambda: node.config.hand.name == 'xacro_test_hand'
                   and node.get_parameter('robot_description').value.startswith('<?xml'), 30,
                   'the latched description')
        assert node.config.hand.joint_names == tuple(f'r_finger{i}_joint1' for i in range(4))
        # joint_states must carry the description's names: the paper's are ignored, r_* accepted
        wait_until(lambda: js_pub.get_subscription_count() >= 1, 10,
                   'the node to subscribe to joint_states')
        js_pub.publish(joint_state({f'finger{i}_joint1': 0.0 for i in range(4)}, 2_000_000_000))
        wait_until(lambda: node.stats().joint_states_ignored >= 1, 30,
                   "the paper's names to be ignored")
        js_pub.publish(joint_state({f'r_finger{i}_joint1': 0.0 for i in range(4)}, 3_000_000_000))
        wait_until(lambda: node.stats().joint_states_accepted >= 1, 30, 'the r_ joint state')
        assert set(node.joint_positions()) == {f'r_finger{i}_joint1' for i in range(4)}
        wait_until(lambda: node.stats().computations >= 1, 60, 'a computation with the new hand')
        assert node.stats().last_verdict == 'ESCAPES'  # flat hand, a small sphere above the palm

        # a bad description: refused with the reason on /diagnostics, the old hand kept
        before = node.config.hand
        pub.publish(String(data='<robot name="broken"><link '
                                'name="a"/></robot>'))  # no collision geometry
        wait_until(lambda: diagnostics_values(node)['robot_description'].startswith('refused:'),
                   30,
                   'the refusal on /diagnostics')
        reason = diagnostics_values(node)['robot_description']
        assert 'no collision geometry' in reason and 'broken' in reason, reason
        (status,) = node.diagnostics().status
        assert status.message.startswith('robot_description refused')
        assert node.config.hand is before
        pub.publish(String(data='<robot'))  # malformed XML
        wait_until(lambda: 'malformed XML' in diagnostics_values(node)['robot_description'], 30,
                   "the malformed description's refusal")
        assert node.config.hand is before

        # a new good description re-builds the hand; joints of the old one are dropped
        pub.publish(String(data=description('l_')))
        wait_until(lambda: node.config.hand.joint_names[0] == 'l_finger0_joint1'
                   and diagnostics_values(node)['robot_description'] == '', 30,
                   'the l_ hand, the refusal cleared')
        assert node.joint_positions() == {}
        assert node.stats().internal_errors == 0
    finally:
        helper.destroy_publisher(pub)
        helper.destroy_publisher(js_pub)
