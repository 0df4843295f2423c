"""
Hands from URDF: the paper's hand, URDF semantics, errors and file safety.

Expected numbers are computed by hand from docs/MISSION.md (metres, radians):
with angles 50°, 40°, 40°, 40° the links of a finger point at 50°, 90°, 130°, 170°
above the outward radial direction, so the fingertip is at

    radius = 0.014 + 0.012·(cos 50° + cos 130° + cos 170°) = 0.014 − 0.012·cos 10° = 0.0021823 m
    z      = 0.012·(sin 50° + sin 130° + sin 170°) + 0.018 = 0.024·sin 50° + 0.012·sin 10° + 0.018
           = 0.0384688 m

and the vertical second links stand at radius 0.014 + 0.012·cos 50° = 0.0217134 m, so two
neighbouring ones (45° apart) are 2·0.0217134·sin 22.5° = 0.0166179 m apart.
"""

from __future__ import annotations

import math
from pathlib import Path
import time

from cage_ros.model.hand import CYLINDER_SIDES, Hand, HandError, PAPER_HAND_URDF
import numpy as np
import pytest

LENGTHS = (0.012, 0.018, 0.012, 0.012)
DEFAULTS = tuple(math.radians(d) for d in (50, 40, 40, 40))
TIP_RADIUS = 0.014 - 0.012 * math.cos(math.radians(10))
TIP_Z = 0.024 * math.sin(math.radians(50)) + 0.012 * math.sin(math.radians(10)) + 0.018
SECOND_LINK_RADIUS = 0.014 + 0.012 * math.cos(math.radians(50))
GAP = 2 * SECOND_LINK_RADIUS * math.sin(math.radians(22.5))


@pytest.fixture(scope='module')
def paper() -> Hand:
    return Hand.load('paper')


def finger_segments(geom, k: int) -> list[np.ndarray]:
    """Return the four (2, 3) segments of finger k, ordered from the palm, each from its joint."""
    out = []
    for j in range(1, 5):
        (piece,) = [p for p, l in zip(geom.pieces, geom.piece_links) if l == f'finger{k}_link{j}']
        assert piece.is_segment
        out.append(piece.vertices)
    # orient each segment from the palm outward: its first vertex nearest the previous end
    prev = 0.014 * np.array([math.cos(k * math.pi / 4), math.sin(k * math.pi / 4), 0.0])
    ordered = []
    for seg in out:
        if np.linalg.norm(seg[1] - prev) < np.linalg.norm(seg[0] - prev):
            seg = seg[::-1]
        assert np.allclose(seg[0], prev, atol=1e-12), 'finger links are not connected'
        ordered.append(seg)
        prev = seg[1]
    return ordered


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- paper hand


def test_paper_hand_loads_by_name(paper):
    assert paper.name == 'paper_hand'
    assert paper.base_frame == 'hand_base'
    assert Hand.paper() is paper  # cached, immutable
    assert PAPER_HAND_URDF.is_file() and PAPER_HAND_URDF.name == 'paper_hand.urdf'


def test_paper_hand_joints_limits_defaults(paper):
    expected = [f'finger{k}_joint{j}' for k in range(8) for j in range(1, 5)]
    assert list(paper.joint_names) == expected
    d = paper.default_positions()
    assert list(d) == expected
    for k in range(8):
        for j in range(1, 5):
            assert d[f'finger{k}_joint{j}'] == pytest.approx(DEFAULTS[j - 1], abs=1e-12)
    assert set(paper.limits().values()) == {(-math.pi / 2, math.pi / 2)}


def test_default_geometry_is_32_segments_and_a_solid_palm(paper):
    assert paper.under_approximation == 0.0  # segments and the convex palm are exact
    g = paper.geometry()
    segments = [p for p in g.pieces if p.is_segment]
    palm = [p for p, l in zip(g.pieces, g.piece_links) if l == 'hand_base']
    assert len(segments) == 32
    # the closed convex palm mesh is one solid piece: an octagonal prism
    assert len(palm) == 1
    assert len(g.pieces) == 32 + 1
    assert len(palm[0].vertices) == 16 and len(palm[0].face_normals) == 10
    assert len(g.spheres) == 0
    palm_pts = np.concatenate([p.vertices for p in palm])
    # the palm: a regular octagon of circumradius 0.014 with vertices at k·45°, z = ±0.001
    assert np.allclose(np.abs(palm_pts[:, 2]), 0.001)
    assert np.allclose(np.hypot(palm_pts[:, 0], palm_pts[:, 1]), 0.014)
    angles = np.round(np.degrees(np.arctan2(palm_pts[:, 1], palm_pts[:, 0])) % 360, 9)
    assert set(angles) == {45.0 * k for k in range(8)}


def test_link_lengths_exact(paper):
    for q in (None, {n: 0.0 for n in paper.joint_names}, {'finger3_joint2': -1.2}):
        g = paper.geometry(q)
        for k in range(8):
            lengths = [np.linalg.norm(s[1] - s[0]) for s in finger_segments(g, k)]
            assert lengths == pytest.approx(LENGTHS, abs=1e-15)


def test_second_links_vertical_at_defaults(paper):
    g = paper.geometry()
    for k in range(8):
        seg = finger_segments(g, k)[1]
        d = seg[1] - seg[0]
        assert d[:2] == pytest.approx([0.0, 0.0], abs=1e-15)
        assert d[2] == pytest.approx(0.018, abs=1e-15)
        assert np.hypot(*seg[0, :2]) == pytest.approx(SECOND_LINK_RADIUS, abs=1e-15)


def test_fingertips_near_axis_at_z_0_0385(paper):
    assert TIP_Z == pytest.approx(0.0384688, abs=1e-7)
    assert TIP_RADIUS == pytest.approx(0.0021823, abs=1e-7)
    g = paper.geometry()
    poses = paper.link_poses()
    for k in range(8):
        tip = finger_segments(g, k)[3][1]
        theta = k * math.pi / 4
        expected = [TIP_RADIUS * math.cos(theta), TIP_RADIUS * math.sin(theta), TIP_Z]
        assert tip == pytest.approx(expected, abs=1e-15)
        assert poses[f'finger{k}_tip'][:3, 3] == pytest.approx(expected, abs=1e-15)


def test_gap_between_neighbouring_second_links(paper):
    assert GAP == pytest.approx(0.0166, abs=1e-4)
    g = paper.geometry()
    second = [finger_segments(g, k)[1] for k in range(8)]
    for k in range(8):
        a, b = second[k], second[(k + 1) % 8]
        # parallel vertical segments at the same heights: their distance is that of their feet
        assert a[:, 2] == pytest.approx(b[:, 2], abs=1e-15)
        assert np.linalg.norm(a[0] - b[0]) == pytest.approx(GAP, abs=1e-12)


@pytest.mark.parametrize('q', [None, {'finger0_joint1': 0.3, 'finger1_joint3': -0.4}, 'zero'])
def test_finger_k_plus_1_is_finger_k_rotated_45_deg(paper, q):
    if q == 'zero':
        q = {n: 0.0 for n in paper.joint_names}
    if q is not None and 'finger0_joint1' in q:  # same posture on every finger
        q = {f'finger{k}_joint{j}': ({1: 0.3, 3: -0.4}.get(j, DEFAULTS[j - 1]))
             for k in range(8) for j in range(1, 5)}
    g = paper.geometry(q)
    r = rot_z(math.pi / 4)
    for k in range(8):
        a = finger_segments(g, k)
        b = finger_segments(g, (k + 1) % 8)
        for sa, sb in zip(a, b):
            assert sa @ r.T == pytest.approx(sb, abs=1e-15)


def test_all_zero_is_flat_radially_outward(paper):
    g = paper.geometry({n: 0.0 for n in paper.joint_names})
    for k in range(8):
        u = np.array([math.cos(k * math.pi / 4), math.sin(k * math.pi / 4), 0.0])
        radii = np.cumsum((0.014,) + LENGTHS)
        for j, seg in enumerate(finger_segments(g, k)):
            assert seg == pytest.approx(np.array([radii[j] * u, radii[j + 1] * u]), abs=1e-15)


def test_positive_joint1_raises_fingertip_and_curls_inwards(paper):
    flat = {n: 0.0 for n in paper.joint_names}
    z0 = paper.link_poses(flat)['finger2_tip'][:3, 3]
    p = paper.link_poses({**flat, 'finger2_joint1': 0.2})['finger2_tip'][:3, 3]
    n = paper.link_poses({**flat, 'finger2_joint1': -0.2})['finger2_tip'][:3, 3]
    assert z0[2] == pytest.approx(0.0, abs=1e-15)
    assert p[2] == pytest.approx(0.054 * math.sin(0.2), abs=1e-15)  # finger 2 is at 90°: +y
    assert n[2] < 0
    # every joint, positive angle: the tip goes up and towards the axis
    for j in range(1, 5):
        tip = paper.link_poses({**flat, f'finger2_joint{j}': 0.2})['finger2_tip'][:3, 3]
        assert tip[2] > 0 and tip[1] < z0[1] and abs(tip[0]) < 1e-15


def test_partial_dict_keeps_defaults(paper):
    g_def = paper.geometry()
    g = paper.geometry({'finger5_joint3': 0.1})
    for k in range(8):
        a, b = finger_segments(g_def, k), finger_segments(g, k)
        for j in range(4):
            same = np.allclose(a[j], b[j], atol=1e-15)
            assert same == (k != 5 or j < 2), (k, j)
    assert paper.positions({'finger5_joint3': 0.1}) == {**paper.default_positions(),
                                                        'finger5_joint3': 0.1}


def test_unknown_joint_names_are_all_named(paper):
    with pytest.raises(HandError) as e:
        paper.geometry({'finger0_joint1': 0.1, 'thumb_joint': 0.0, 'finger9_joint1': 0.2})
    assert 'thumb_joint' in str(e.value) and 'finger9_joint1' in str(e.value)
    assert isinstance(e.value, ValueError)


@pytest.mark.parametrize('bad', [float('nan'), float('inf'), -float('inf'), 'abc', None])
def test_non_finite_values_refused(paper, bad):
    with pytest.raises(HandError, match='finger1_joint2'):
        paper.geometry({'finger1_joint2': bad})


def test_check_limits(paper):
    paper.geometry({'finger0_joint1': 1.5}, check_limits=True)
    paper.geometry({'finger0_joint1': 2.0})  # allowed unless asked
    with pytest.raises(HandError, match='finger0_joint1'):
        paper.geometry({'finger0_joint1': 2.0}, check_limits=True)


def test_urdf_from_string_equals_urdf_from_file(paper):
    text = PAPER_HAND_URDF.read_text()
    for h in (Hand.from_urdf(text), Hand.load(text), Hand.from_urdf(text.encode()),
              Hand.load(str(PAPER_HAND_URDF))):
        assert h.joint_names == paper.joint_names
        assert h.default_positions() == paper.default_positions()
        assert h.limits() == paper.limits()
        q = {'finger4_joint2': 0.33, 'finger7_joint4': -0.1}
        ga, gb = h.geometry(q), paper.geometry(q)
        assert ga.piece_links == gb.piece_links
        for a, b in zip(ga.pieces, gb.pieces):
            assert np.array_equal(a.vertices, b.vertices)


def test_geometry_is_fast(paper):
    rng = np.random.default_rng(0)
    qs = [dict(zip(paper.joint_names, rng.uniform(-1, 1, 32))) for _ in range(50)]
    paper.geometry(qs[0])
    t = time.perf_counter()
    for q in qs:
        paper.geometry(q)
    per_call = (time.perf_counter() - t) / len(qs)
    assert per_call < 0.02  # measured ≈ 0.6 ms; loose bound for a busy machine


def test_generator_reproduces_shipped_files(tmp_path):
    import importlib.util

    script = Path(__file__).resolve().parents[2] / 'scripts' / 'make_paper_hand.py'
    spec = importlib.util.spec_from_file_location('make_paper_hand', script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.paper_hand_urdf() == PAPER_HAND_URDF.read_text()
    assert mod.palm_stl() == (PAPER_HAND_URDF.parent / 'paper_palm.stl').read_text()


# ----------------------------------------------------------------------------- custom URDF

TETRA_OBJ = """v 0 0 0
v 0.01 0 0
v 0 0.01 0
v 0 0 0.01
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""

CUSTOM = """<?xml version="1.0"?>
<robot name="custom">
  <link name="base">
    <collision>
      <origin xyz="0.1 0 0" rpy="0 0 1.5707963267948966"/>
      <geometry><box size="0.02 0.04 0.06"/></geometry>
    </collision>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="carriage"/>
    <origin xyz="0 0 0.5"/>
    <axis xyz="2 0 0"/>
    <limit lower="-0.1" upper="0.2" effort="1" velocity="1"/>
  </joint>
  <link name="carriage">
    <collision>
      <origin xyz="0.01 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <joint name="hinge" type="revolute">
    <parent link="carriage"/><child link="arm"/>
    <origin xyz="0 0 0.1" rpy="1.5707963267948966 0 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <link name="arm">
    <collision>
      <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="plate_joint" type="fixed">
    <parent link="arm"/><child link="plate"/>
    <origin xyz="0.2 0 0"/>
  </joint>
  <link name="plate">
    <collision>
      <geometry><mesh filename="meshes/tetra.obj" scale="2 1 1"/></geometry>
    </collision>
  </link>
  <joint name="follow" type="prismatic">
    <parent link="base"/><child link="follower"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="slide" multiplier="-1" offset="0.05"/>
  </joint>
  <link name="follower">
    <collision><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <joint name="spin" type="continuous">
    <parent link="base"/><child link="wheel"/>
    <limit lower="0.5" upper="0.7" effort="1" velocity="1"/>
  </joint>
  <link name="wheel"/>
</robot>
"""


@pytest.fixture()
def custom_file(tmp_path) -> Path:
    (tmp_path / 'meshes').mkdir()
    (tmp_path / 'meshes' / 'tetra.obj').write_text(TETRA_OBJ)
    path = tmp_path / 'custom.urdf'
    path.write_text(CUSTOM)
    return path


def pieces_of(g, link):
    return [p for p, l in zip(g.pieces, g.piece_links) if l == link]


def same_point_set(a, b, tol=1e-12):
    a, b = np.asarray(a), np.asarray(b)
    return len(a) == len(b) and all(np.min(np.linalg.norm(b - p, axis=1)) < tol for p in a)


def test_custom_joints_limits_defaults(custom_file):
    h = Hand.from_urdf(custom_file)
    assert h.base_frame == 'base'
    assert h.joint_names == ('slide', 'hinge', 'spin')  # fixed and mimic joints excluded
    assert h.limits() == {'slide': (-0.1, 0.2), 'hinge': (-3.0, 3.0),
                          'spin': (-math.inf, math.inf)}
    assert h.default_positions() == {'slide': 0.0, 'hinge': 0.0, 'spin': 0.0}
    with pytest.raises(HandError, match='mimic'):
        h.geometry({'follow': 0.1})


def test_custom_primitives_at_hand_computed_poses(custom_file):
    h = Hand.from_urdf(custom_file, convex_mesh_as_solid=False)
    g = h.geometry({'slide': 0.1, 'hinge': math.pi / 2})

    # box rotated 90° about z, centred at (0.1, 0, 0): extents 0.02 (x) × 0.01 (y) × 0.03 (z)
    # halves
    (box,) = pieces_of(g, 'base')
    corners = [[x, y, z] for x in (0.08, 0.12) for y in (-0.01, 0.01) for z in (-0.03, 0.03)]
    assert same_point_set(box.vertices, corners)
    assert len(box.face_normals) == 6 and len(box.edge_dirs) == 3

    # prismatic: the axis (2, 0, 0) is normalised, carriage at (0.1, 0, 0.5)
    # sphere at carriage + (0.01, 0, 0); mimic follower at −0.1 + 0.05 = −0.05 along x
    by_link = dict(zip(g.sphere_links, g.spheres))
    assert by_link['carriage'] == pytest.approx([0.11, 0.0, 0.5, 0.05], abs=1e-15)
    assert by_link['follower'] == pytest.approx([-0.05, 0.0, 0.0, 0.02], abs=1e-15)

    # hinge origin rpy (π/2, 0, π/2): R0 = Rz(π/2)·Rx(π/2) maps arm x→y, y→z, z→x of the
    # carriage; after q = π/2 about arm z, a point (a, b, c) of the arm is at
    # carriage (c, −b, a) + (0, 0, 0.1), i.e. base (0.1 + c, −b, 0.6 + a).
    (prism,) = pieces_of(g, 'arm')
    v = prism.vertices
    assert len(v) == 2 * CYLINDER_SIDES
    assert set(np.round(v[:, 2], 12)) == {0.6, 0.8}
    assert np.hypot(v[:, 0] - 0.1, v[:, 1]) == pytest.approx(np.full(len(v), 0.01), abs=1e-15)
    assert h.under_approximation == pytest.approx(0.01 * (1 - math.cos(math.pi / 16)))

    # mesh: tetrahedron scaled (2, 1, 1), plate at arm (0.2, 0, 0) → base (0.1 + c, −b, 0.8 + a)
    tris = pieces_of(g, 'plate')
    assert len(tris) == 4 and all(len(t.vertices) == 3 for t in tris)
    pts = np.unique(np.round(np.concatenate([t.vertices for t in tris]), 12), axis=0)
    assert same_point_set(pts, [[0.1, 0, 0.8], [0.1, 0, 0.82], [0.1, -0.01, 0.8], [0.11, 0, 0.8]])


def test_custom_revolute_generic_angle(custom_file):
    # arm x axis after q about arm z: R0·(cos q, sin q, 0) = (0, cos q, sin q) in the carriage
    h = Hand.from_urdf(custom_file)
    q = 0.3
    t = h.link_poses({'slide': -0.05, 'hinge': q})['arm']
    assert t[:3, 3] == pytest.approx([-0.05, 0.0, 0.6], abs=1e-15)
    assert t[:3, 0] == pytest.approx([0.0, math.cos(q), math.sin(q)], abs=1e-15)
    assert t[:3, 2] == pytest.approx([1.0, 0.0, 0.0], abs=1e-15)  # the hinge axis
    # the explicit fixed-axis convention R = Rz(y)·Ry(p)·Rx(r), then the joint rotation
    rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
    rz = rot_z(math.pi / 2)
    assert t[:3, :3] == pytest.approx(rz @ rx @ rot_z(q), abs=1e-15)


def test_cylinder_radius_zero_is_segment_and_degenerate_box(tmp_path):
    urdf = """<robot name="r"><link name="a">
      <collision><origin xyz="1 2 3" rpy="0 0 0"/><geometry><cylinder radius="0" length="0.4"/></geometry></collision>
      <collision><geometry><box size="0.1 0.2 0"/></geometry></collision>
    </link></robot>"""  # noqa: E501 - the XML as written
    g = Hand.from_urdf(urdf).geometry()
    seg, flat = g.pieces
    assert seg.is_segment and same_point_set(seg.vertices, [[1, 2, 2.8], [1, 2, 3.2]])
    assert len(flat.vertices) == 4 and len(flat.face_normals) == 2  # a flat rectangle


def test_convex_mesh_as_triangles_option():
    h = Hand.from_urdf(PAPER_HAND_URDF, convex_mesh_as_solid=False)
    palm = pieces_of(h.geometry(), 'hand_base')
    assert len(palm) == 28  # octagonal prism: 2·6 fan triangles + 8·2 side triangles
    assert all(len(p.vertices) == 3 and len(p.face_normals) == 2 for p in palm)


# ----------------------------------------------------------------------------- file safety


def test_mesh_outside_allowed_folders_is_refused(tmp_path):
    inside = tmp_path / 'robot'
    inside.mkdir()
    (tmp_path / 'outside.obj').write_text(TETRA_OBJ)
    template = ('<robot name="r"><link name="a"><collision><geometry><mesh filename="{}"/>'
                '</geometry></collision></link></robot>')
    for name in ('../outside.obj', str(tmp_path / 'outside.obj'),
                 f"file://{tmp_path / 'outside.obj'}",
                 '/etc/passwd', 'package://other_pkg/meshes/x.stl',
                 'package://cage_ros/../../../etc/passwd',
                 'http://example.com/x.stl'):
        path = inside / 'r.urdf'
        path.write_text(template.format(name))
        with pytest.raises(HandError) as e:
            Hand.from_urdf(path)
        assert name in str(e.value)
    # a symbolic link inside the folder that points outside is refused as well
    (inside / 'link.obj').symlink_to(tmp_path / 'outside.obj')
    (inside / 'r.urdf').write_text(template.format('link.obj'))
    with pytest.raises(HandError, match='link.obj'):
        Hand.from_urdf(inside / 'r.urdf')
    # inside the URDF's folder: fine, also as file://
    (inside / 'ok.obj').write_text(TETRA_OBJ)
    for name in ('ok.obj', f"file://{inside / 'ok.obj'}"):
        (inside / 'r.urdf').write_text(template.format(name))
        assert len(Hand.from_urdf(inside / 'r.urdf',
                                  convex_mesh_as_solid=False).geometry().pieces) == 4
    # as text: relative names need base_dir; another package needs package_dirs
    with pytest.raises(HandError, match='ok.obj'):
        Hand.from_urdf(template.format('ok.obj'))
    assert len(Hand.from_urdf(template.format('ok.obj'), base_dir=inside).geometry().pieces) == 1
    text = template.format('package://my_hand/ok.obj')
    assert len(Hand.from_urdf(text, package_dirs={'my_hand': inside}).geometry().pieces) == 1


def test_missing_mesh_is_named(tmp_path):
    (tmp_path / 'r.urdf').write_text(
        '<robot name="r"><link name="a"><collision><geometry>'
        '<mesh filename="nope.stl"/></geometry></collision></link></robot>'
    )
    with pytest.raises(HandError, match='nope.stl'):
        Hand.from_urdf(tmp_path / 'r.urdf')


def test_xml_entities_refused(tmp_path):
    secret = tmp_path / 'secret.txt'
    secret.write_text('x')
    xxe = (f'<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY e SYSTEM "file://{secret}">]>'
           '<robot name="&e;"><link name="a"/></robot>')
    with pytest.raises(HandError, match='entity'):
        Hand.from_urdf(xxe)


# ----------------------------------------------------------------------------- bad URDFs


@pytest.mark.parametrize('text, words', [
    ("<robot name='r'><link name='a'></robot>", 'malformed XML'),
    (b'this is not xml', 'malformed'),
    ("<robot name='r'><link name='a'/><link name='a'/></robot>", 'duplicate link'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='fixed'>"
     "<parent link='b'/><child link='a'/></joint><joint name='k' type='fixed'>"
     "<parent link='a'/><child link='b'/></joint></robot>", 'cycle'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='continuous'>"
     "<parent link='a'/><child link='b'/><mimic joint='ghost'/></joint></robot>", "'ghost'"),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='continuous'>"
     "<parent link='a'/><child link='b'/><axis xyz='0 0 0'/></joint></robot>", 'zero joint axis'),
    ("<robot name='r'></robot>", 'no <link>'),
    ("<notarobot name='r'><link name='a'/></notarobot>", '<robot>'),
    ("<robot name='r'><link name='a'/><link name='b'/></robot>", 'several root links'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='floating'>"
     "<parent link='a'/><child link='b'/></joint></robot>", 'floating'),
    ("<robot name='r'><link name='a'/><joint name='j' type='fixed'>"
     "<parent link='a'/><child link='zz'/></joint></robot>", "'zz'"),
    ("<robot name='r'><link name='a'><collision><geometry><cylinder length='1'/></geometry>"
     '</collision></link></robot>', 'radius'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
     "<parent link='a'/><child link='b'/></joint></robot>", '<limit>'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='prismatic'>"
     "<parent link='a'/><child link='b'/><limit lower='1' upper='-1'/></joint></robot>", 'limits'),
])
def test_bad_urdf_raises_hand_error(text, words):
    with pytest.raises(HandError) as e:
        Hand.from_urdf(text)
    assert words in str(e.value)


def test_empty_and_missing_sources():
    with pytest.raises(HandError):
        Hand.from_urdf(b'')
    with pytest.raises(HandError, match='not found'):
        Hand.from_urdf('/no/such/hand.urdf')
    with pytest.raises(HandError, match='built-in'):
        Hand.load('no_such_hand')


def test_defaults_clamped_into_limits_without_ros2_control():
    text = ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
            "<parent link='a'/><child link='b'/><axis xyz='0 0 1'/>"
            "<limit lower='0.2' upper='0.5' effort='1' velocity='1'/></joint></robot>")
    assert Hand.from_urdf(text).default_positions() == {'j': 0.2}


# ----------------------------------------------------------------------------- cross-checks


def test_fk_agrees_with_yourdfpy_scene_graph(custom_file, paper):
    """
    Our FK against yourdfpy's own (slow) scene-graph FK, mimic joint included.

    yourdfpy does not normalise a prismatic axis (ROS does: KDL's Joint normalises it),
    so the comparison uses a unit axis.
    """
    import yourdfpy

    custom_file.write_text(CUSTOM.replace('<axis xyz="2 0 0"/>', '<axis xyz="1 0 0"/>'))
    rng = np.random.default_rng(1)
    for path, hand in ((custom_file, Hand.from_urdf(custom_file)), (PAPER_HAND_URDF, paper)):
        ref = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
        for _ in range(3):
            q = {n: float(rng.uniform(max(lo, -1.5), min(hi, 1.5))) for n,
                 (lo, hi) in hand.limits().items()}
            ref.update_cfg(q)
            poses = hand.link_poses(q)
            for link in hand.link_names:
                assert poses[link] == pytest.approx(ref.get_transform(link, hand.base_frame),
                                                    abs=1e-12), link


def test_chained_mimic():
    def pj(name, mimic=''):
        return (f"<joint name='{name}' type='prismatic'><parent link='a'/><child link='{name}_l'/>"
                "<axis xyz='1 0 0'/><limit lower='-9' upper='9' effort='1' "
                f"velocity='1'/>{mimic}</joint>"
                f"<link name='{name}_l'/>")
    text = ("<robot name='r'><link name='a'/>" + pj('j1')
            + pj('j2', "<mimic joint='j1' multiplier='2' offset='0.1'/>")
            + pj('j3', "<mimic joint='j2' multiplier='3' offset='0.2'/>") + '</robot>')
    h = Hand.from_urdf(text)
    assert h.joint_names == ('j1',)
    poses = h.link_poses({'j1': 0.5})
    assert poses['j2_l'][0, 3] == pytest.approx(2 * 0.5 + 0.1)
    assert poses['j3_l'][0, 3] == pytest.approx(3 * (2 * 0.5 + 0.1) + 0.2)
