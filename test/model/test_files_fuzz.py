"""
Fuzzing the file readers with hypothesis: scene files, URDF text and mesh bytes.

The property, for every reader: any input either loads into a valid object or raises the
package's own error (SceneError, HandError, ShapeError) — never another exception, never a
hang (each example must finish within the profile's deadline, conftest.FUZZ_DEADLINE, and a
watchdog ends a run that hangs outright).  Inputs are both structured (the files' own
vocabulary with hostile values: names that collide, numbers that are huge, NaN or not numbers,
file names outside the allowed folders, counts that lie) and raw (arbitrary text and bytes,
and mutations of valid files: truncation, flipped bytes, insertions, overwritten counts).

Example counts come from the hypothesis profile (test/conftest.py): ``ci`` by default, bounded;
``make fuzz`` runs ``HYPOTHESIS_PROFILE=long CAGE_ROS_FUZZ_FACTOR=20``.
"""

from __future__ import annotations

import faulthandler
import math
from pathlib import Path
import re
import shutil
import struct
import sys
import tempfile
from xml.sax.saxutils import quoteattr

from cage_ros.engine import objects
from cage_ros.engine.objects import MESH_FORMATS, ObjectShape, ShapeError
from cage_ros.engine.orientations import VALID_SIZES
from cage_ros.model.hand import Hand, HandError, PAPER_HAND_URDF
from cage_ros.model.scene import load_scene, load_yaml_text, parse_scene, Scene, SceneError
from conftest import fuzz_examples
from hypothesis import event, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
import yaml

#: a whole property (all its examples) taking longer than this is a hang: dump the stacks, exit
WATCHDOG_BASE_S = 300.0
WATCHDOG_PER_EXAMPLE_S = 2.0


@pytest.fixture(autouse=True)
def watchdog(request):
    examples = getattr(getattr(request.function, '_hypothesis_internal_use_settings', None),
                       'max_examples', 100)
    faulthandler.dump_traceback_later(WATCHDOG_BASE_S + WATCHDOG_PER_EXAMPLE_S * examples,
                                      exit=True, file=sys.stderr)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


# ----------------------------------------------------------------------------- a workspace

TETRA = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], dtype=float)
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _seed_meshes() -> dict[str, bytes]:
    """
    Return a small closed mesh in every supported format.

    (the seeds that mutations start from).
    """
    import trimesh

    mesh = trimesh.Trimesh(TETRA, TETRA_FACES)
    seeds = {}
    for name, file_type in (('stl', 'stl'), ('stl_ascii', 'stl_ascii'), ('obj', 'obj'),
                            ('ply', 'ply'),
                            ('off', 'off'), ('dae', 'dae')):
        data = mesh.export(file_type=file_type)
        seeds[name] = data.encode() if isinstance(data, str) else data
    seeds['ply_ascii'] = trimesh.exchange.ply.export_ply(mesh, encoding='ascii')
    return seeds


@pytest.fixture(scope='module')
def workspace():
    """Yield a folder with a URDF's neighbours: valid and hostile meshes, and a file outside it."""
    root = Path(tempfile.mkdtemp(prefix='cage_fuzz_'))
    inside = root / 'robot'
    (inside / 'meshes').mkdir(parents=True)
    seeds = _seed_meshes()
    for name, data in seeds.items():
        ext = name.split('_')[0]
        (inside / 'meshes' / f'{name}.{ext}').write_bytes(data)
    (inside / 'meshes' / 'billion.stl').write_bytes(
        b'\0' * 80 + struct.pack('<I', 10**9) + b'\0' * 50
    )
    (inside / 'meshes' / 'empty.obj').write_bytes(b'')
    (root / 'outside.stl').write_bytes(seeds['stl'])
    (inside / 'hand.urdf').write_text("<robot name='h'><link name='a'/></robot>")
    yield Workspace(root, inside, seeds)
    shutil.rmtree(root, ignore_errors=True)


class Workspace(dict):
    """The fuzz folder; a short repr, so that failure reports show the input, not the seeds."""

    def __init__(self, root: Path, inside: Path, seeds: dict):
        super().__init__(root=root, inside=inside, seeds=seeds)

    def __repr__(self) -> str:
        return f"Workspace({self['root']})"


# ----------------------------------------------------------------------------- checks


def check_hand(hand: Hand) -> None:
    """Check that a loaded hand is usable: defaults inside the limits, finite geometry."""
    assert isinstance(hand, Hand)
    q = hand.default_positions()
    hand.positions(q, check_limits=True)
    geom = hand.geometry()
    for piece in geom.pieces:
        assert np.all(np.isfinite(piece.vertices))
    assert np.all(np.isfinite(geom.spheres))
    for pose in hand.link_poses().values():
        assert np.all(np.isfinite(pose))


def check_shape(shape: ObjectShape) -> None:
    assert isinstance(shape, ObjectShape) and (shape.parts or shape.is_sphere)
    assert math.isfinite(shape.circumradius) and shape.circumradius > 0
    assert math.isfinite(shape.inradius) and 0 <= shape.inradius <= shape.circumradius
    assert np.all(np.isfinite(shape.vertices()))


def check_scene(scene: Scene) -> None:
    assert isinstance(scene, Scene)
    assert scene.position.shape == (3,) and np.all(np.isfinite(scene.position))
    assert abs(float(np.linalg.norm(scene.orientation)) - 1.0) < 1e-9
    assert scene.grid.orientations in VALID_SIZES and scene.grid.voxel_size > 0
    assert scene.mode in ('nominal', 'certified')
    assert all(isinstance(v, float) and math.isfinite(v) for v in scene.joints.values())
    check_shape(scene.obj)


def _why(exc: Exception) -> str:
    """Return the kind of a refusal, for hypothesis's statistics (--hypothesis-show-statistics)."""
    text = re.sub(r"'[^']*'|\"[^\"]*\"|/\S*|<URDF text>|\d+(\.\d+)?(e[-+]?\d+)?", '_', str(exc))
    return ' '.join(text.split()[:6])


def load_hand(source, **kwargs):
    try:
        hand = Hand.from_urdf(source, **kwargs)
    except HandError as exc:
        assert str(exc) and '\n' not in str(exc)
        event(f'refused: {_why(exc)}')
        return None
    check_hand(hand)
    event('loaded')
    return hand


def load_mesh(path):
    try:
        shape = objects.mesh(path)
    except ShapeError as exc:
        assert str(exc) and '\n' not in str(exc)
        event(f'refused: {_why(exc)}')
        return None
    check_shape(shape)
    event('loaded')
    return shape


def load_scene_text(text: str, base_dir: Path):
    try:
        scene = parse_scene(load_yaml_text(text), base_dir=base_dir)
    except SceneError as exc:
        assert str(exc) and '\n' not in str(exc)
        event(f'refused: {_why(exc)}')
        return None
    check_scene(scene)
    event('loaded')
    return scene


# ----------------------------------------------------------------------------- strategies

#: numbers as URDF attributes spell them: ordinary, extreme, not numbers at all
NUMBER_TEXT = st.one_of(
    st.floats(-1.0, 1.0).map(repr),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**30, 10**30).map(str),
    st.sampled_from(['', ' ', 'x', '1e400', '-1e400', 'nan', 'inf', '0x10', '1,5', '--1',
                     '1e-400']),
)
VEC_TEXT = st.one_of(st.lists(st.floats(-1.0, 1.0).map(repr), min_size=3,
                              max_size=3).map(' '.join),
                     st.lists(NUMBER_TEXT, min_size=0, max_size=4).map(' '.join))
#: few names, so that links and joints collide, form cycles and refer to each other
NAME = st.sampled_from(['a', 'b', 'c', 'd', '', 'a b', '<&>'])
MESH_NAMES = st.sampled_from([
    'meshes/stl.stl', 'meshes/stl_ascii.stl', 'meshes/obj.obj', 'meshes/ply.ply',
    'meshes/ply_ascii.ply',
    'meshes/off.off', 'meshes/dae.dae', 'meshes/billion.stl', 'meshes/empty.obj',
    'meshes/missing.stl',
    '../outside.stl', '/etc/passwd', 'file:///etc/hostname',
    'package://cage_ros/data/hands/paper_palm.stl',
    'package://cage_ros/../../../etc/passwd', 'package://other/x.stl', 'http://example.com/x.stl',
    'meshes/%00.stl', 'meshes', '', 'meshes/' + 'x' * 300 + '.stl', 'hand.urdf',
])


def attrs(**values) -> str:
    return ''.join(f' {k}={quoteattr(v)}' for k, v in values.items() if v is not None)


def maybe(strategy):
    return st.one_of(st.none(), strategy)


@st.composite
def geometry_xml(draw) -> str:
    kind = draw(st.sampled_from(['box', 'cylinder', 'sphere', 'mesh', 'capsule', 'none']))
    if kind == 'box':
        inner = f'<box{attrs(size=draw(maybe(VEC_TEXT)))}/>'
    elif kind == 'cylinder':
        inner = (
            f'<cylinder{attrs(radius=draw(maybe(NUMBER_TEXT)), length=draw(maybe(NUMBER_TEXT)))}/>'
        )
    elif kind == 'sphere':
        inner = f'<sphere{attrs(radius=draw(maybe(NUMBER_TEXT)))}/>'
    elif kind == 'mesh':
        inner = f'<mesh{attrs(filename=draw(MESH_NAMES), scale=draw(maybe(VEC_TEXT)))}/>'
    elif kind == 'capsule':
        inner = "<capsule radius='0.1' length='0.2'/>"
    else:
        inner = ''
    return f'<geometry>{inner}</geometry>' if draw(st.booleans()) or inner else ''


@st.composite
def origin_xml(draw) -> str:
    if draw(st.booleans()):
        return ''
    return f'<origin{attrs(xyz=draw(maybe(VEC_TEXT)), rpy=draw(maybe(VEC_TEXT)))}/>'


@st.composite
def link_xml(draw) -> str:
    collisions = ''.join(f'<collision>{draw(origin_xml())}{draw(geometry_xml())}</collision>'
                         for _ in range(draw(st.integers(0, 3))))
    visual = (
        "<visual><geometry><mesh filename='/etc/shadow'/></geometry></visual>"
        if draw(st.booleans())
        else ''
    )
    return f'<link{attrs(name=draw(maybe(NAME)))}>{collisions}{visual}</link>'


@st.composite
def joint_xml(draw) -> str:
    jtype = draw(st.sampled_from(['revolute', 'continuous', 'prismatic', 'fixed', 'floating',
                                  'planar', 'hinge']))
    parts = [draw(origin_xml())]
    if draw(st.booleans()):
        parts.append(f'<parent{attrs(link=draw(maybe(NAME)))}/>')
    if draw(st.booleans()):
        parts.append(f'<child{attrs(link=draw(maybe(NAME)))}/>')
    if draw(st.booleans()):
        parts.append(f'<axis{attrs(xyz=draw(maybe(VEC_TEXT)))}/>')
    if draw(st.booleans()):
        parts.append(
            f'<limit{attrs(lower=draw(maybe(NUMBER_TEXT)), upper=draw(maybe(NUMBER_TEXT)))}'
            " effort='1' velocity='1'/>"
        )
    if draw(st.integers(0, 3)) == 0:
        parts.append(
            f'<mimic{attrs(joint=draw(maybe(NAME)), multiplier=draw(maybe(NUMBER_TEXT)), offset=draw(maybe(NUMBER_TEXT)))}/>'  # noqa: E501
        )
    return f"<joint{attrs(name=draw(maybe(NAME)), type=jtype)}>{''.join(parts)}</joint>"


@st.composite
def ros2_control_xml(draw) -> str:
    joints = ''.join(
        f"<joint{attrs(name=draw(NAME))}><state_interface name='position'>"
        f"<param name='initial_value'>{draw(NUMBER_TEXT)}</param></state_interface></joint>"
        for _ in range(draw(st.integers(0, 2))))
    return f"<ros2_control name='x' type='system'>{joints}</ros2_control>"


@st.composite
def urdf_text(draw) -> str:
    """Return a URDF from the format's own vocabulary, with hostile names and values."""
    body = [draw(link_xml()) for _ in range(draw(st.integers(0, 4)))]
    body += [draw(joint_xml()) for _ in range(draw(st.integers(0, 4)))]
    if draw(st.integers(0, 3)) == 0:
        body.append(draw(ros2_control_xml()))
    body = draw(st.permutations(body))
    root = draw(st.sampled_from(['robot'] * 6 + ['Robot', 'urdf:robot']))
    return f"<{root}{attrs(name=draw(maybe(NAME)))}>{''.join(body)}</{root}>"


@st.composite
def valid_urdf(draw) -> str:
    """
    Return a chain of 1–4 links with finite values (so that most examples load).

    Hostile meshes.
    """
    n = draw(st.integers(1, 4))
    small = st.floats(-0.5, 0.5).map(repr)
    vec = st.lists(small, min_size=3, max_size=3).map(' '.join)
    parts = []
    for i in range(n):
        geom = draw(st.sampled_from(['box', 'cylinder', 'sphere', 'mesh']))
        g = {
            'box': f"<box size='{draw(st.lists(st.floats(0, 0.1).map(repr), min_size=3, max_size=3).map(' '.join))}'/>",  # noqa: E501
            'cylinder': f"<cylinder radius='{draw(st.floats(0, 0.05))!r}' "
            f"length='{draw(st.floats(0, 0.1))!r}'/>",
            'sphere': f"<sphere radius='{draw(st.floats(0, 0.05))!r}'/>",
            'mesh': f'<mesh{attrs(filename=draw(MESH_NAMES))}/>',
        }[geom]
        parts.append(f"<link name='l{i}'><collision><origin xyz='{draw(vec)}' rpy='{draw(vec)}'/>"
                     f'<geometry>{g}</geometry></collision></link>')
        if i:
            jtype = draw(st.sampled_from(['revolute', 'continuous', 'prismatic', 'fixed']))
            lo, hi = sorted(draw(st.lists(st.floats(-3, 3), min_size=2, max_size=2)))
            mimic = (
                f"<mimic joint='j{i - 1}' multiplier='{draw(small)}'/>"
                if i > 1 and draw(st.booleans())
                else ''
            )
            parts.append(f"<joint name='j{i}' type='{jtype}'><parent link='l{i - 1}'/><child "
                         f"link='l{i}'/>"
                         f"<origin xyz='{draw(vec)}'/><axis xyz='{draw(vec)}'/>"
                         f"<limit lower='{lo!r}' upper='{hi!r}' effort='1' "
                         f"velocity='1'/>{mimic}</joint>")
    return f"<robot name='v'>{''.join(parts)}</robot>"


@st.composite
def mutated(draw, seed: bytes, max_ops: int = 4) -> bytes:
    """
    ``seed`` with a few edits.

    Truncation, flipped/overwritten/inserted/deleted bytes, a 32-bit count overwritten, a decimal
    number replaced by a huge or negative one.
    """
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(st.sampled_from(['truncate', 'flip', 'insert', 'delete', 'int32', 'number',
                                   'overwrite']))
        pos = draw(st.integers(0, max(0, len(data) - 1)))
        if op == 'truncate':
            del data[pos:]
        elif op == 'flip' and data:
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == 'insert':
            data[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif op == 'delete':
            del data[pos:pos + draw(st.integers(1, 64))]
        elif op == 'int32':
            value = draw(st.sampled_from([0, 1, 3, 2**31 - 1, 2**32 - 1, 10**9, 20_001]))
            data[pos:pos + 4] = struct.pack('<I', value)
        elif op == 'number':
            matches = list(re.finditer(rb'\d+', bytes(data)))
            if matches:
                m = draw(st.sampled_from(matches))
                big = draw(st.sampled_from([b'0', b'-1', b'1000000000', b'99999999999999999999',
                                            b'1e308', b'nan']))
                data[m.start():m.end()] = big
        elif op == 'overwrite':
            junk = draw(st.binary(min_size=1, max_size=16))
            data[pos:pos + len(junk)] = junk
    return bytes(data)


SEED_NAMES = ['stl', 'stl_ascii', 'obj', 'ply', 'ply_ascii', 'off', 'dae']


# ----------------------------------------------------------------------------- meshes


@settings(max_examples=fuzz_examples(100))
@given(data=st.data())
def test_fuzz_mesh_mutations(workspace, data):
    """Mutated mesh files load into a valid object, or ShapeError — as an object and in a URDF."""
    name = data.draw(st.sampled_from(SEED_NAMES))
    blob = data.draw(mutated(workspace['seeds'][name]))
    path = workspace['inside'] / f"fuzz.{name.split('_')[0]}"
    path.write_bytes(blob)
    load_mesh(path)
    urdf = workspace['inside'] / 'fuzz.urdf'
    urdf.write_text("<robot name='m'><link name='a'><collision><geometry><mesh "
                    f"filename='{path.name}'/>"
                    '</geometry></collision></link></robot>')
    load_hand(urdf)


@given(blob=st.binary(max_size=2048), ext=st.sampled_from(MESH_FORMATS + ('glb', '3mf', '')))
def test_fuzz_mesh_bytes(workspace, blob, ext):
    """Arbitrary bytes under any extension: a valid object or ShapeError."""
    path = workspace['inside'] / (f'raw.{ext}' if ext else 'raw')
    path.write_bytes(blob)
    load_mesh(path)


# ----------------------------------------------------------------------------- URDFs


@given(text=urdf_text())
def test_fuzz_urdf_structured(workspace, text):
    """Structured URDFs with hostile values give a usable Hand or a HandError."""
    load_hand(text, base_dir=workspace['inside'])


@settings(max_examples=fuzz_examples(100))
@given(text=valid_urdf())
def test_fuzz_urdf_mostly_valid(workspace, text):
    """Plausible chains (most load): the loaded hands are usable."""
    load_hand(text, base_dir=workspace['inside'])


_SMALL_URDF = (b"<?xml version='1.0'?><robot name='s'><link name='base'><collision><geometry>"
               b"<mesh filename='meshes/obj.obj' scale='1 1 1'/></geometry></collision></link>"
               b"<joint name='j' type='revolute'><parent link='base'/><child link='tip'/>"
               b"<origin xyz='0 0 0.1' rpy='0 0 0'/><axis xyz='0 0 1'/>"
               b"<limit lower='-1' upper='1' effort='1' velocity='1'/></joint>"
               b"<link name='tip'><collision><geometry><cylinder radius='0' "
               b"length='0.05'/></geometry>"
               b"</collision></link><ros2_control name='s' type='system'><joint name='j'>"
               b"<state_interface name='position'><param name='initial_value'>0.5</param>"
               b'</state_interface></joint></ros2_control></robot>')


@given(data=st.data())
def test_fuzz_urdf_mutations(workspace, data):
    """A small valid URDF with bytes edited: a usable Hand or HandError."""
    load_hand(data.draw(mutated(_SMALL_URDF, max_ops=3)), base_dir=workspace['inside'])


@settings(max_examples=fuzz_examples(25))
@given(data=st.data())
def test_fuzz_paper_urdf_mutations(data):
    """The shipped paper hand (32 joints, a mesh palm) with bytes edited."""
    load_hand(data.draw(mutated(PAPER_HAND_URDF.read_bytes(), max_ops=2)),
              base_dir=PAPER_HAND_URDF.parent)


@given(blob=st.one_of(st.binary(max_size=1024),
                      st.text(max_size=512).map(lambda t: '<robot>' + t)))
def test_fuzz_urdf_raw(blob):
    """Arbitrary bytes, and arbitrary text inside <robot>: HandError (or, rarely, a Hand)."""
    load_hand(blob)


# ----------------------------------------------------------------------------- scene files

SCENE_STRINGS = st.sampled_from(['paper', 'box', 'sphere', 'cylinder', 'cone', 'mesh', 'prism',
                                 'nominal',
                                 'certified', 'auto', 'hand.urdf', 'meshes/obj.obj',
                                 'meshes/billion.stl',
                                 'meshes/empty.obj', '../outside.stl', '/dev/zero', 'meshes', '',
                                 '1e-3'])
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 10), st.integers(-10**400, 10**400),
    st.floats(-1.0, 1.0), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(VALID_SIZES),
    SCENE_STRINGS, st.text(max_size=8),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)
NUMBERS3 = st.lists(st.one_of(st.floats(-0.05, 0.05), SCALARS), min_size=0, max_size=5)


@st.composite
def scene_data(draw) -> dict:
    """
    Return a scene mapping.

    The schema's keys (and some others), each with plausible or hostile values.
    """
    obj = {}
    if draw(st.booleans()):
        obj['type'] = draw(st.one_of(st.sampled_from(['box', 'sphere', 'cylinder', 'cone',
                                                      'mesh']), SCALARS))
    if draw(st.booleans()):
        obj['dimensions'] = draw(st.one_of(st.lists(st.floats(0.001, 0.05), min_size=1,
                                                    max_size=3), NUMBERS3, VALUES))
    if draw(st.integers(0, 2)) == 0:
        obj['file'] = draw(st.one_of(SCENE_STRINGS, SCALARS))
    if draw(st.integers(0, 3)) == 0:
        obj['scale'] = draw(st.one_of(st.floats(0.1, 2.0), SCALARS))
    data = {'object': obj if draw(st.integers(0, 5)) else draw(VALUES)}
    pose = {'position': draw(st.one_of(st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
                                       NUMBERS3))}
    if draw(st.booleans()):
        pose['orientation'] = draw(st.one_of(st.just([0.0, 0.0, 0.0, 1.0]), NUMBERS3))
    data['pose'] = pose if draw(st.integers(0, 5)) else draw(VALUES)
    if draw(st.booleans()):
        data['grid'] = draw(st.one_of(st.fixed_dictionaries({}, optional={
            'voxel_size': st.one_of(st.floats(0.001, 0.01), SCALARS),
            'box_size': st.one_of(st.floats(0.01, 0.2), st.just('auto'), SCALARS),
            'orientations': st.one_of(st.sampled_from(VALID_SIZES), SCALARS),
            'box_center': NUMBERS3}), VALUES))
    if draw(st.booleans()):
        data['joints'] = draw(st.one_of(st.dictionaries(
            st.sampled_from(['finger0_joint1', 'finger7_joint4', 'nope', '']),
            st.one_of(st.floats(-1, 1), SCALARS), max_size=3), VALUES))
    if draw(st.booleans()):
        data['hand'] = draw(st.one_of(SCENE_STRINGS, SCALARS))
    if draw(st.booleans()):
        data['mode'] = draw(st.one_of(st.sampled_from(['nominal', 'certified']), SCALARS))
    if draw(st.integers(0, 5)) == 0:
        data[draw(st.text(max_size=6))] = draw(VALUES)
    for key in draw(st.lists(st.sampled_from(sorted(data)), max_size=2, unique=True)):
        del data[key]
    return data


@given(data=scene_data(), flow=st.booleans())
def test_fuzz_scene_structured(workspace, data, flow):
    """Scene mappings with hostile values, written as YAML: a valid Scene or SceneError."""
    text = yaml.safe_dump(data, default_flow_style=flow, allow_unicode=True)
    load_scene_text(text, workspace['inside'])


@st.composite
def plausible_scene(draw) -> dict:
    """
    Return a scene that mostly makes sense (so that most examples load).

    One value now and then hostile: the loaded scenes are checked.
    """
    def odd(strategy):  # a value of the strategy, or (one time in twelve) anything
        return draw(SCALARS) if draw(st.integers(0, 11)) == 0 else draw(strategy)

    kind = draw(st.sampled_from(['box', 'sphere', 'cylinder', 'cone', 'mesh']))
    count = {'box': 3, 'sphere': 1, 'cylinder': 2, 'cone': 2, 'mesh': 0}[kind]
    obj = {'type': kind}
    if kind == 'mesh':
        obj['file'] = draw(st.sampled_from(['meshes/obj.obj', 'meshes/stl.stl',
                                            'meshes/stl_ascii.stl',
                                            'meshes/ply.ply', 'meshes/off.off', 'meshes/dae.dae',
                                            'meshes/billion.stl', '../outside.stl']))
        if draw(st.booleans()):
            obj['scale'] = odd(st.floats(0.1, 3.0))
    else:
        obj['dimensions'] = odd(st.lists(st.floats(0.001, 0.05), min_size=count, max_size=count))
    data = {'object': obj,
            'pose': {'position': odd(st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3))}}
    if draw(st.booleans()):
        q = draw(st.lists(st.floats(-1, 1), min_size=4,
                          max_size=4).filter(lambda v: sum(x * x for x in v) > 0.01))
        n = math.sqrt(sum(x * x for x in q))
        data['pose']['orientation'] = odd(st.just([x / n for x in q]))
    if draw(st.booleans()):
        data['grid'] = {'voxel_size': odd(st.floats(0.001, 0.01)),
                        'orientations': odd(st.sampled_from(VALID_SIZES))}
        if draw(st.booleans()):
            data['grid']['box_size'] = odd(st.one_of(st.floats(0.05, 0.2), st.just('auto')))
    if draw(st.booleans()):
        names = draw(st.lists(st.sampled_from(['finger0_joint1', 'finger3_joint2',
                                               'finger7_joint4']),
                              max_size=3, unique=True))
        data['joints'] = {name: odd(st.floats(-1.5, 1.5)) for name in names}
    if draw(st.booleans()):
        data['mode'] = odd(st.sampled_from(['nominal', 'certified']))
    if draw(st.integers(0, 7)) == 0:
        data['hand'] = draw(st.sampled_from(['paper', 'hand.urdf', 'meshes/obj.obj',
                                             'nothing.urdf']))
    return data


@given(data=plausible_scene())
def test_fuzz_scene_mostly_valid(workspace, data):
    """Plausible scenes (most load, meshes of every format included): the loaded ones are valid."""
    load_scene_text(yaml.safe_dump(data), workspace['inside'])


YAML_TOKENS = st.sampled_from(['object:', 'pose:', 'grid:', 'joints:', 'hand:', 'mode:', 'type:',
                               'box',
                               'mesh', 'file:', 'dimensions:', 'position:', '[', ']', '{', '}',
                               ',', '-',
                               '&a', '*a', '<<:', '!!python/object:os.system', '!!binary', '!!set',
                               '?',
                               "'", '"', '|', '>', '#', '---', '...', '%YAML 1.1', '\n', '\n  ',
                               '  ', ' ',
                               '\t', '0.02', '1e400', '.nan', '.inf', '-0', '0x1f', '1_000',
                               '2001-12-14',
                               '~', 'null', 'yes', 'paper', 'meshes/obj.obj', '\x00', '\ufeff',
                               '\u2028'])


@given(tokens=st.lists(YAML_TOKENS, max_size=40))
def test_fuzz_scene_token_soup(workspace, tokens):
    """YAML made of the syntax's and the schema's tokens in any order: Scene or SceneError."""
    load_scene_text(' '.join(tokens), workspace['inside'])


@given(blob=st.binary(max_size=1024))
def test_fuzz_scene_file_bytes(workspace, blob):
    """Arbitrary bytes as a scene file (encoding errors included): Scene or SceneError."""
    path = workspace['inside'] / 'fuzz_scene.yaml'
    path.write_bytes(blob)
    try:
        scene = load_scene(path)
    except SceneError as exc:
        assert '\n' not in str(exc)
        event(f'refused: {_why(exc)}')
    else:
        check_scene(scene)
        event('loaded')


@given(text=st.text(max_size=512))
def test_fuzz_scene_text(workspace, text):
    load_scene_text(text, workspace['inside'])
