"""
The monitor's intake rules and its configuration.

Without ROS (cage_ros.monitor.intake, cage_ros.monitor.params): joint-state checks and clamping,
prismatic joints, tolerances.
"""

from __future__ import annotations

import math
import re

from cage_ros.monitor.intake import IntakeError, joint_update, OutOfLimitsError, prismatic_joints
from cage_ros.monitor.params import build_config, PARAMETERS
import pytest


def test_joint_update_rules():
    limits = {j: (-1.6, 1.6) for j in ('a', 'b')}
    up = joint_update(['a', 'arm', 'b'], [0.1, float('nan'), 0.2], limits)
    assert up.positions == {'a': 0.1,
                            'b': 0.2} and up.ignored == ('arm',)  # NaN of another robot: ignored
    up = joint_update(['a'], [2.0], limits)
    assert up.positions == {'a': 1.6} and up.clamped == ('a',)
    with pytest.raises(IntakeError, match='2 joint names but 1 positions'):
        joint_update(['a', 'b'], [0.1], limits)
    with pytest.raises(IntakeError, match='non-finite.*a=nan'):
        joint_update(['a', 'b'], [float('nan'), 0.1], limits)
    with pytest.raises(IntakeError, match='non-finite.*b=inf'):
        joint_update(['a', 'b'], [0.0, float('inf')], limits)
    with pytest.raises(IntakeError, match="duplicate joint name.*'a'"):
        joint_update(['a', 'a'], [0.0, 0.1], limits)


def test_joint_update_clamps_noise_and_refuses_readings_far_outside_the_limits():
    """
    Issue 15.

    Within the tolerance of a limit a reading is clamped (encoder noise); beyond it (1e300, a unit
    mistake) the whole message is refused, for rad and m tolerances alike.
    """
    limits = {'hinge': (-1.0, 1.0), 'slide': (0.0, 0.02), 'spin': (-math.inf, math.inf)}
    tol = {'hinge': 0.05, 'slide': 0.005, 'spin': 0.05}
    up = joint_update(['hinge', 'slide', 'spin'], [1.04, -0.004, 1e6], limits, tolerance=tol)
    assert up.positions == {'hinge': 1.0, 'slide': 0.0, 'spin': 1e6}
    assert up.clamped == ('hinge', 'slide')
    for names, values, shown in ((['hinge', 'slide'], [1e300, 0.01], 'hinge=1e+300'),
                                 (['hinge', 'slide'], [-1.06, 0.01], 'hinge=-1.06'),
                                 (['slide'], [0.026], 'slide=0.026'),
                                 (['slide', 'hinge'], [-0.0051, 0.0], 'slide=-0.0051')):
        with pytest.raises(OutOfLimitsError,
                           match=rf'far outside the URDF limits.*{re.escape(shown)}.*'
                                 'message dropped'):
            joint_update(names, values, limits, tolerance=tol)
    # without tolerances (the plain function's default) every finite reading is clamped
    assert joint_update(['hinge'], [1e300], limits).positions == {'hinge': 1.0}


#: a gripper with one prismatic and one revolute joint
SLIDE_HINGE_URDF = """<robot name="slide_hinge">
  <link name="base"><collision><geometry><box size="0.02 0.02 0.02"/></geometry></collision></link>
  <joint name="slide" type="prismatic"><parent link="base"/><child link="carriage"/>
    <origin xyz="0 0 0.03"/><axis xyz="1 0 0"/><limit lower="-0.01" upper="0.02" effort="1" velocity="1"/>
  </joint>
  <link name="carriage"><collision><geometry><sphere radius="0.01"/></geometry></collision></link>
  <joint name="hinge" type="revolute"><parent link="carriage"/><child link="finger"/>
    <origin xyz="0 0 0.02"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <link name="finger"><collision><geometry><box size="0.005 0.005 0.03"/></geometry></collision></link>
</robot>"""  # noqa: E501 - the XML as written


def test_prismatic_joints_are_read_from_the_urdf():
    from cage_ros.model.hand import Hand

    hand = Hand.from_urdf(SLIDE_HINGE_URDF)
    assert prismatic_joints(hand.urdf_xml, hand.joint_names) == {'slide'}
    assert prismatic_joints(Hand.paper().urdf_xml, Hand.paper().joint_names) == frozenset()
    assert prismatic_joints('not xml', ['slide']) == frozenset()


def test_limit_tolerances_come_from_the_parameters():
    values = {p.name: p.default for p in PARAMETERS}
    values.update(hand=SLIDE_HINGE_URDF, joint_limit_tolerance=0.1,
                  prismatic_limit_tolerance=0.002,
                  voxel_size=0.004, object_position=[0.0, 0.0, 0.02])
    cfg = build_config(values)
    assert cfg.limit_tolerance == {'slide': 0.002, 'hinge': 0.1}
