#!/usr/bin/env python3
"""
Generate the paper's eight-finger hand: ``cage_ros/data/hands/paper_hand.urdf`` and its palm mesh.

Run from anywhere::

    python scripts/make_paper_hand.py            # writes into cage_ros/data/hands/, with the
                                                 # prebuilt paper_hand.npz (fast loading)
    python scripts/make_paper_hand.py --out DIR  # writes elsewhere

Geometry (docs/MISSION.md; metres, radians)
-------------------------------------------
* Base link ``hand_base``; its frame is the hand frame.  The palm is a solid regular
  octagon inscribed in a circle of radius 0.014 m, centred on the z axis in the plane
  z = 0, with vertices at angles k·45°.  It is stored as a thin octagonal prism mesh
  (``paper_palm.stl``, z ∈ [−0.001, 0.001]).
* Finger k (k = 0…7) sits at the palm vertex at angle θ_k = k·45° counter-clockwise from
  +x.  It has four revolute joints ``finger{k}_joint{j}`` (j = 1…4 from the palm) and links
  ``finger{k}_link{j}`` of lengths 0.012, 0.018, 0.012, 0.012 m; a fixed joint puts the
  frame ``finger{k}_tip`` at the fingertip.
* Each joint frame has its x axis along the finger (at zero: radially outward) and the
  joint axis is its −y axis, i.e. the normal of the finger's plane (the plane through the
  z axis and the vertex) oriented so that a POSITIVE angle turns the finger from radially
  outward towards +z and then towards the central axis.
* A link's collision geometry is a cylinder of radius 0 from joint j to joint j+1: a line
  segment, the paper's volume-less limb.  The visual cylinders have a small radius so
  that RViz shows them; visuals are never used for collision.
* Default posture 50°, 40°, 40°, 40° (docs/MISSION.md) is stored in the URDF itself as the
  ``initial_value`` of each joint's position state interface in a ``<ros2_control>``
  block (the ros2_control convention, which also starts mock hardware in that posture;
  parsers that do not know the block ignore it).
* Joint limits [−π/2, π/2]: the paper gives none.  This range contains the flat open hand
  (all zero), the paper's posture and everything up to a right angle at every joint in
  both directions, so "what if" queries can open, close and over-extend the fingers; it
  stops short of folding a link back onto its predecessor (a 180° fold), which no real
  finger does.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

PALM_RADIUS = 0.014  # m, circumradius of the octagon
PALM_THICKNESS = 0.002  # m, z ∈ [−0.001, 0.001]
N_FINGERS = 8
LINK_LENGTHS = (0.012, 0.018, 0.012, 0.012)  # m, from the palm outwards
DEFAULT_ANGLES_DEG = (50.0, 40.0, 40.0, 40.0)
JOINT_LIMIT = math.pi / 2  # rad, symmetric
VISUAL_RADIUS = 0.0008  # m, display only
EFFORT, VELOCITY = 1.0, 2.0  # nominal; the URDF spec requires them, the paper gives none

PALM_MESH = 'paper_palm.stl'
URDF_NAME = 'paper_hand.urdf'
PREBUILT_NAME = 'paper_hand.npz'
PACKAGE_URL = 'package://cage_ros/data/hands/'


def _fmt(x: float) -> str:
    """Shortest exact text for a float (repr), with -0.0 written as 0."""
    if x == 0.0:
        return '0'
    return repr(float(x))


def _vec(*xs: float) -> str:
    return ' '.join(_fmt(x) for x in xs)


def palm_triangles() -> list[tuple[tuple[float, float, float], ...]]:
    """Triangles of the octagonal prism, counter-clockwise seen from outside (outward normals)."""
    h = PALM_THICKNESS / 2
    ring = [(PALM_RADIUS * math.cos(k * math.pi / 4), PALM_RADIUS * math.sin(k * math.pi / 4))
            for k in range(N_FINGERS)]
    top = [(x, y, h) for x, y in ring]
    bottom = [(x, y, -h) for x, y in ring]
    tris = []
    for k in range(1, N_FINGERS - 1):  # fans
        tris.append((top[0], top[k], top[k + 1]))
        tris.append((bottom[0], bottom[k + 1], bottom[k]))
    for k in range(N_FINGERS):  # sides
        k1 = (k + 1) % N_FINGERS
        tris.append((bottom[k], bottom[k1], top[k1]))
        tris.append((bottom[k], top[k1], top[k]))
    return tris


def palm_stl() -> str:
    """ASCII STL of the palm (metres)."""

    def sub(a, b):
        return tuple(p - q for p, q in zip(a, b))

    lines = ['solid paper_palm']
    for a, b, c in palm_triangles():
        u, v = sub(b, a), sub(c, a)
        n = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
        norm = math.sqrt(sum(x * x for x in n))
        n = tuple(x / norm for x in n)
        lines.append(f'  facet normal {_vec(*n)}')
        lines.append('    outer loop')
        for p in (a, b, c):
            lines.append(f'      vertex {_vec(*p)}')
        lines.append('    endloop')
        lines.append('  endfacet')
    lines.append('endsolid paper_palm')
    return '\n'.join(lines) + '\n'


def _segment_link(name: str, length: float, material: str) -> str:
    # A cylinder's axis is its local z, centred at its origin: pitch +90° turns z onto the
    # link's x axis, and the centre goes half-way along the link.
    origin = f'<origin xyz="{_vec(length / 2, 0, 0)}" rpy="{_vec(0, math.pi / 2, 0)}"/>'
    return f"""  <link name="{name}">
    <visual>
      {origin}
      <geometry><cylinder radius="{_fmt(VISUAL_RADIUS)}" length="{_fmt(length)}"/></geometry>
      <material name="{material}"/>
    </visual>
    <collision>
      {origin}
      <geometry><cylinder radius="0" length="{_fmt(length)}"/></geometry>
    </collision>
  </link>
"""


def paper_hand_urdf() -> str:
    """Return the URDF text of the paper's hand."""
    out = [f"""<?xml version="1.0"?>
<!-- Generated by scripts/make_paper_hand.py; edit that script, not this file.
     The caging paper's hand (docs/MISSION.md).  Units: metres, radians.
     Collision: palm = solid octagonal plate (mesh), limbs = cylinders of radius 0
     (line segments, no volume).  Visual radii are for display only. -->
<robot name="paper_hand">
  <material name="palm_grey"><color rgba="0.6 0.6 0.65 1"/></material>
  <material name="finger_blue"><color rgba="0.2 0.4 0.8 1"/></material>

  <link name="hand_base">
    <visual>
      <geometry><mesh filename="{PACKAGE_URL}{PALM_MESH}"/></geometry>
      <material name="palm_grey"/>
    </visual>
    <collision>
      <geometry><mesh filename="{PACKAGE_URL}{PALM_MESH}"/></geometry>
    </collision>
  </link>
"""]
    for k in range(N_FINGERS):
        theta = k * math.pi / 4
        out.append(f'\n  <!-- finger {k}: at {k * 45} degrees -->\n')
        parent = 'hand_base'
        # joint 1 at the palm vertex, x axis radially outward
        origin = (
            f'<origin xyz="{_vec(PALM_RADIUS * math.cos(theta), PALM_RADIUS * math.sin(theta), 0)}"'  # noqa: E501
            f' rpy="{_vec(0, 0, theta)}"/>'
        )
        for j, length in enumerate(LINK_LENGTHS, start=1):
            link = f'finger{k}_link{j}'
            out.append(f"""  <joint name="finger{k}_joint{j}" type="revolute">
    <parent link="{parent}"/>
    <child link="{link}"/>
    {origin}
    <axis xyz="0 -1 0"/>
    <limit lower="{_fmt(-JOINT_LIMIT)}" upper="{_fmt(JOINT_LIMIT)}" \
effort="{_fmt(EFFORT)}" velocity="{_fmt(VELOCITY)}"/>
  </joint>
""")
            out.append(_segment_link(link, length, 'finger_blue'))
            parent = link
            origin = f'<origin xyz="{_vec(length, 0, 0)}" rpy="0 0 0"/>'
        out.append(f"""  <joint name="finger{k}_tip_joint" type="fixed">
    <parent link="{parent}"/>
    <child link="finger{k}_tip"/>
    {origin}
  </joint>
  <link name="finger{k}_tip"/>
""")
    out.append("""
  <!-- Default posture (docs/MISSION.md: 50, 40, 40, 40 degrees), read by cage_ros as the
       initial_value of each position state interface. -->
  <ros2_control name="paper_hand" type="system">
    <hardware><plugin>mock_components/GenericSystem</plugin></hardware>
""")
    for k in range(N_FINGERS):
        for j, deg in enumerate(DEFAULT_ANGLES_DEG, start=1):
            out.append(f"""    <joint name="finger{k}_joint{j}">
      <command_interface name="position"/>
      <state_interface name="position"><param name="initial_value">{_fmt(math.radians(deg))}</param></state_interface>
    </joint>
""")  # noqa: E501 - the XML lines as written
    out.append('  </ros2_control>\n</robot>\n')
    return ''.join(out)


def main(argv=None) -> int:
    default_out = Path(__file__).resolve().parent.parent / 'cage_ros' / 'data' / 'hands'
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=default_out,
                        help=f'output folder (default {default_out})')
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / URDF_NAME).write_text(paper_hand_urdf())
    (args.out / PALM_MESH).write_text(palm_stl())
    print(f'wrote {args.out / URDF_NAME} and {args.out / PALM_MESH}')
    if args.out.resolve() == default_out.resolve():
        write_prebuilt(args.out)
    else:
        print(f'(the prebuilt {PREBUILT_NAME} is written only into {default_out})')
    return 0


def write_prebuilt(folder: Path) -> Path:
    """
    Build the hand from the URDF in ``folder`` and store it as ``paper_hand.npz`` there.

    ``Hand.paper()`` then loads it without parsing the URDF (no yourdfpy / trimesh import), as long
    as the URDF and the palm mesh are unchanged.
    """
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from cage_ros.model.hand import Hand, save_prebuilt

    urdf = folder / URDF_NAME
    out = folder / PREBUILT_NAME
    save_prebuilt(Hand.from_urdf(urdf), out, [urdf, folder / PALM_MESH])
    print(f'wrote {out} ({out.stat().st_size} bytes)')
    return out


if __name__ == '__main__':
    raise SystemExit(main())
