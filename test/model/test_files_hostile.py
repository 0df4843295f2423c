"""
Hostile and damaged files.

URDFs, meshes, scene files and bags are refused with the package's own error (HandError /
ShapeError / SceneError / BagError) that says what and why — promptly, without reading other files,
without blocking on a FIFO and without allocating what a header claims; `cage-ros` turns each into
exit status 2 and one line on stderr.

"Promptly" is checked with a generous bound (:data:`PROMPT_S`) that only a hang or a
quadratic blow-up exceeds; "without huge memory" by the peak of Python's traced allocations
(numpy's arrays included) and by the process's peak RSS.
"""

from __future__ import annotations

from contextlib import contextmanager
import os
from pathlib import Path
import resource
import shutil
import struct
import subprocess
import sys
import time
import tracemalloc

from cage_ros.engine import objects
from cage_ros.engine.objects import MAX_MESH_BYTES, MAX_MESH_TRIANGLES, ShapeError
from cage_ros.model import hand as hand_module
from cage_ros.model.hand import Hand, HandError, MAX_URDF_BYTES, MAX_URDF_ELEMENTS
from cage_ros.model.scene import load_scene, MAX_SCENE_BYTES, SceneError
from cage_ros.ros import replay
from cage_ros.tools.cli import main
import lxml.etree  # noqa: F401 - imported here, so that no refusal is charged for the import
import numpy as np
import pytest
import trimesh  # noqa: F401
import yaml  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
BAGS = ROOT / 'test' / 'data' / 'bags'
#: a refusal taking longer than this is a hang (they take milliseconds here)
PROMPT_S = 20.0
#: Python allocations (numpy included) a refusal may make at its peak
TRACED_PEAK_BYTES = 32 * 2**20
#: growth of the process's peak RSS a refusal may cause
RSS_PEAK_GROWTH = 200 * 2**20
BILLION = 10**9

TETRA_OBJ = 'v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n'
SCENE = 'object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'


# ----------------------------------------------------------------------------- helpers

_opened: list[str] | None = None


def _audit(event, args):
    if (
        _opened is not None
        and event == 'open'
        and args
        and isinstance(args[0], (str, bytes, os.PathLike))
    ):
        _opened.append(os.fsdecode(args[0]))


sys.addaudithook(_audit)


@contextmanager
def files_opened():
    """Collect the paths of the files opened inside the block (Python's audit hook)."""
    global _opened
    _opened = []
    try:
        yield _opened
    finally:
        _opened = None


def _peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def refused(error, fn, *args, match: str | tuple = (), **kwargs) -> str:
    """
    Run ``fn``.

    It must raise ``error`` (a subclass is fine, nothing else), promptly and without large
    allocations. Returns the message; each ``match`` must appear in it.
    """
    rss0 = _peak_rss()
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        with pytest.raises(Exception) as info:
            fn(*args, **kwargs)
    finally:
        elapsed = time.monotonic() - t0
        _, traced_peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert isinstance(info.value, error), f'expected {error.__name__}, got {info.value!r}'
    message = str(info.value)
    for word in (match,) if isinstance(match, str) else match:
        assert word in message, f'{word!r} not in {message!r}'
    assert '\n' not in message, f'the message is not one line: {message!r}'
    assert elapsed < PROMPT_S, f'took {elapsed:.1f} s'
    assert traced_peak < TRACED_PEAK_BYTES, f'allocated {traced_peak / 2**20:.0f} MiB'
    assert _peak_rss() - rss0 < RSS_PEAK_GROWTH, 'the peak RSS grew by more than 200 MiB'
    return message


def urdf_with_mesh(folder: Path, filename: str, extra: str = '') -> Path:
    path = folder / 'robot.urdf'
    path.write_text('<robot name="r"><link name="a"><collision><geometry><mesh '
                    f'filename="{filename}" {extra}/>'
                    '</geometry></collision></link></robot>')
    return path


def binary_stl(triangles: np.ndarray, header: bytes = b'binary',
               count: int | None = None) -> bytes:
    tris = np.asarray(triangles, dtype='<f4').reshape(-1, 3, 3)
    rec = np.zeros(len(tris), dtype=[('n', '<f4', 3), ('v', '<f4', (3, 3)), ('a', '<u2')])
    rec['v'] = tris
    return (
        header.ljust(80, b' ')[:80]
        + struct.pack('<I', len(tris) if count is None else count)
        + rec.tobytes()
    )


TETRA = np.array([[[0, 0, 0], [0, 0.01, 0], [0.01, 0, 0]], [[0, 0, 0], [0.01, 0, 0], [0, 0, 0.01]],
                  [[0, 0, 0], [0, 0, 0.01], [0, 0.01, 0]],
                  [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]])


def ascii_stl(triangles) -> str:
    body = ''.join('facet normal 0 0 0\n outer loop\n' + ''.join(f'  vertex {x} {y} {z}\n' for x,
                                                                 y, z in t)
                   + ' endloop\nendfacet\n' for t in np.asarray(triangles).reshape(-1, 3, 3))
    return f'solid t\n{body}endsolid t\n'


#: hostile mesh files: name → (content, words the refusal must contain)
HOSTILE_MESHES = {
    'billion.stl': (binary_stl(TETRA[:1], count=BILLION), 'claims 1000000000 triangles'),
    # a binary STL whose 80-byte header starts with "solid", as some CAD exports write it
    'billion_solid.stl': (binary_stl(TETRA[:1], header=b'solid binary', count=BILLION),
                          'claims 1000000000'),
    'short_header.stl': (binary_stl(TETRA, count=5), 'claims 5 triangles'),
    'ascii_many.stl': (ascii_stl(np.zeros((MAX_MESH_TRIANGLES + 1, 3, 3))),
                       f'{MAX_MESH_TRIANGLES + 1} triangles'),
    'nan.stl': (ascii_stl(np.full((4, 3, 3), np.nan)),
                'nan.stl'),  # trimesh drops NaN: no triangles
    'huge.obj': (TETRA_OBJ.replace('v 0.01 0 0', 'v 1e307 0 0'), 'huge.obj'),
    'tiny.stl': (b'\x00' * 20, 'not an STL file'),
    'many_faces.obj': ('v 0 0 0\nv 1 0 0\nv 0 1 0\n' + 'f 1 2 3\n' * (MAX_MESH_TRIANGLES + 1),
                       f'{MAX_MESH_TRIANGLES + 1} faces'),
    'billion_ascii.ply': ('ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty '
                          'float y\n'
                          'property float z\nelement face 1000000000\nproperty list uchar int '
                          'vertex_indices\n'
                          'end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n', 'claims 1000000000 face'),
    'billion_binary.ply': (b'ply\nformat binary_little_endian 1.0\nelement vertex '
                           b'1000000000\nproperty float x\n'
                           b'property float y\nproperty float z\nend_header\n' + b'\0' * 36,
                           'claims 1000000000 vertex'),
    'no_end_header.ply': (b'ply\nformat ascii 1.0\nelement vertex 3\n' + b'0 0 0\n' * 20000,
                          'end_header'),
    'bad_count.ply': ('ply\nformat ascii 1.0\nelement vertex lots\nend_header\n',
                      'malformed PLY element count'),
    'billion.off': ('OFF\n1000000000 1000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n',
                    'claims 1000000000'),
    'billion.dae': ('<?xml version="1.0"?><COLLADA '
                    'xmlns="http://www.collada.org/2005/11/COLLADASchema" '
                    'version="1.4.1"><library_geometries><geometry id="g"><mesh>'
                    '<triangles count="1000000000"><p>0 1 2</p></triangles></mesh></geometry>'
                    '</library_geometries></COLLADA>', 'claims 1000000000'),
    'entities.dae': ('<?xml version="1.0"?><!DOCTYPE c [<!ENTITY a "aaaaaaaaaa"><!ENTITY b '
                     '"&a;&a;&a;&a;&a;">'
                     ']><COLLADA>&b;</COLLADA>', 'DTD'),
    'scene.glb': (b'glTF' + b'\0' * 100, 'not supported'),
    'archive.zip': (b'PK\x03\x04' + b'\0' * 100, 'not supported'),
    'noext': (b'solid x\nendsolid x\n', 'not supported'),
}


#: a hand's collision meshes have no per-file limit of MAX_MESH_TRIANGLES, only the hand's
#: memory-based MAX_HAND_TRIANGLES in all (issue 14): the files over the object limit are
#: replaced by files over the hand's
HOSTILE_HAND_MESHES = {k: v for k,
                       v in HOSTILE_MESHES.items() if k not in ('ascii_many.stl',
                                                                'many_faces.obj')}
HOSTILE_HAND_MESHES.update(
    {
        'hand_many_faces.obj': (
            'v 0 0 0\nv 1 0 0\nv 0 1 0\n' + 'f 1 2 3\n' * (hand_module.MAX_HAND_TRIANGLES + 1),
            (
                f'{hand_module.MAX_HAND_TRIANGLES + 1} faces',
                'collision meshes may have',
                'bytes each',
            ),
        ),
        # a well-formed binary STL (its size matches its header) with one triangle too many
        'hand_many.stl': (
            binary_stl(np.zeros((hand_module.MAX_HAND_TRIANGLES + 1, 3, 3))),
            (
                f'claims {hand_module.MAX_HAND_TRIANGLES + 1} triangles',
                f'{hand_module.MAX_HAND_TRIANGLES} triangles in all',
            ),
        ),
    }
)


@pytest.fixture()
def mesh_dir(tmp_path) -> Path:
    for name, (content, _) in {**HOSTILE_MESHES, **HOSTILE_HAND_MESHES}.items():
        path = tmp_path / name
        path.write_bytes(content.encode() if isinstance(content, str) else content)
    return tmp_path


# ----------------------------------------------------------------------------- meshes


@pytest.mark.parametrize('name', sorted(HOSTILE_MESHES))
def test_hostile_mesh_object_is_refused(mesh_dir, name):
    words = HOSTILE_MESHES[name][1]
    refused(ShapeError, objects.mesh, mesh_dir / name, match=words)


@pytest.mark.parametrize('name', sorted(HOSTILE_HAND_MESHES))
def test_hostile_mesh_in_a_urdf_is_refused(mesh_dir, name):
    path = urdf_with_mesh(mesh_dir, name)
    words = HOSTILE_HAND_MESHES[name][1]
    refused(HandError, Hand.from_urdf, path,
            match=(str(path), "link 'a'", *((words,) if isinstance(words, str) else words)))


def test_mesh_files_that_are_not_regular_files(tmp_path):
    os.mkfifo(tmp_path / 'fifo.stl')  # opening it for reading would block until a writer comes
    (tmp_path / 'folder.stl').mkdir()
    (tmp_path / 'empty.stl').write_bytes(b'')
    with open(tmp_path / 'huge.stl', 'wb') as fh:  # sparse: no disk space used
        fh.truncate(MAX_MESH_BYTES + 1)
    cases = {'fifo.stl': 'not a regular file', 'folder.stl': 'directory', 'empty.stl': 'empty',
             'huge.stl': f'at most {MAX_MESH_BYTES}', 'missing.stl': 'not found'}
    for name, words in cases.items():
        refused(ShapeError, objects.mesh, tmp_path / name, match=words)
        refused(HandError, Hand.from_urdf, urdf_with_mesh(tmp_path, name), match=words)
    refused(ShapeError, objects.mesh, '/dev/zero.stl', match='not found')
    refused(ShapeError, objects.mesh, tmp_path / ('x' * 5000 + '.stl'), match='File name too long')


def test_a_mesh_file_opens_no_other_file(tmp_path):
    """
    An OBJ's mtllib (here a FIFO next to it: opening it would block) and textures are not read.

    Nor is any file other than the URDF and its mesh.
    """
    (tmp_path / 'evil.mtl').unlink(missing_ok=True)
    os.mkfifo(tmp_path / 'evil.mtl')
    (tmp_path / 'part.obj').write_text('mtllib evil.mtl\nusemtl m\n' + TETRA_OBJ)
    urdf = urdf_with_mesh(tmp_path, 'part.obj')
    with files_opened() as opened:
        shape = objects.mesh(tmp_path / 'part.obj')
        hand = Hand.from_urdf(urdf)
    assert shape.kind == 'mesh' and len(hand.geometry().pieces) == 1
    assert {Path(p).name for p in opened if str(tmp_path) in p} == {'part.obj',
                                                                    'robot.urdf'}, opened


def test_urdf_mesh_names_that_cannot_be_files(tmp_path):
    for name in ('a%00b.stl', 'package://cage_ros/a%00b.stl', 'x' * 5000 + '.stl'):
        message = refused(HandError, Hand.from_urdf, urdf_with_mesh(tmp_path, name))
        assert len(message) < 600


@pytest.mark.parametrize('scale, ok', [('1 2', False), ('nan 1 1', False), ('1 1 1 1', False),
                                       ('1e999 1 1', False), ('0.5', True), ('1 2 3', True)])
def test_urdf_mesh_scale(tmp_path, scale, ok):
    (tmp_path / 't.obj').write_text(TETRA_OBJ)
    path = urdf_with_mesh(tmp_path, 't.obj', f'scale="{scale}"')
    if ok:
        assert len(Hand.from_urdf(path).geometry().pieces) == 1
    else:
        refused(HandError, Hand.from_urdf, path, match='scale')


def test_hand_triangle_budget(tmp_path, monkeypatch):
    """Mesh triangles of the whole hand are bounded: each becomes an obstacle piece."""
    monkeypatch.setattr(hand_module, 'MAX_HAND_TRIANGLES', 10)
    (tmp_path / 't.obj').write_text(TETRA_OBJ)  # a closed convex mesh: one solid piece
    (tmp_path / 'open.obj').write_text(TETRA_OBJ.rsplit('f', 1)[0])  # 3 triangles, not closed
    links = ''.join(f'<link name="l{i}"><collision><geometry><mesh '
                    'filename="open.obj"/></geometry>'
                    f'</collision></link><joint name="j{i}" type="fixed"><parent link="base"/>'
                    f'<child link="l{i}"/></joint>' for i in range(4))
    (tmp_path / 'r.urdf').write_text(f'<robot name="r"><link name="base"/>{links}</robot>')
    refused(HandError, Hand.from_urdf, tmp_path / 'r.urdf', match='more than 10 triangles')
    (tmp_path / 'r.urdf').write_text('<robot name="r"><link '
                                     f'name="base"/>{links.replace("open.obj", "t.obj")}</robot>')
    assert len(Hand.from_urdf(tmp_path / 'r.urdf').geometry().pieces) == 4


# ----------------------------------------------------------------------------- URDFs


def test_urdf_files_that_are_not_regular_files(tmp_path):
    os.mkfifo(tmp_path / 'fifo.urdf')
    (tmp_path / 'empty.urdf').write_bytes(b'')
    with open(tmp_path / 'huge.urdf', 'wb') as fh:
        fh.truncate(MAX_URDF_BYTES + 1)
    refused(HandError, Hand.from_urdf, tmp_path / 'fifo.urdf', match='not a regular file')
    refused(HandError, Hand.from_urdf, '/dev/zero', match='not a regular file')
    refused(HandError, Hand.from_urdf, tmp_path, match='directory')
    refused(HandError, Hand.from_urdf, tmp_path / 'empty.urdf', match='malformed XML')
    refused(HandError, Hand.from_urdf, tmp_path / 'huge.urdf', match=f'at most {MAX_URDF_BYTES}')
    refused(HandError, Hand.from_urdf, tmp_path / 'missing.urdf', match='not found')
    refused(HandError, Hand.from_urdf, 'a\0b.urdf', match='cannot read')
    refused(HandError, Hand.from_urdf, 'x' * 5000, match='File name too long')
    refused(HandError, Hand.load, 'x' * 5000, match='no built-in hand')


def _chain(n: int, mimic: bool = False) -> str:
    links = ''.join(f"<link name='l{i}'/>" for i in range(n))
    joints = ''.join(
        f"<joint name='j{i}' type='revolute'><parent link='l{i}'/><child link='l{i + 1}'/>"
        f"<axis xyz='0 0 1'/><limit lower='-1' upper='1'/>"
        + (f"<mimic joint='j{i - 1}' multiplier='1' offset='0.001'/>" if mimic and i else '')
        + '</joint>'
        for i in range(n - 1)
    )
    return f"<robot name='r'>{links}{joints}</robot>"


@pytest.mark.parametrize('text, words', [
    ('', 'empty'),
    (b'', 'malformed XML'),
    (b'\x00\x01\x02 binary', 'malformed XML'),
    ("\ufeff<robot name='r'/>", 'no <link>'),  # a byte-order mark first: still URDF text
    ("<robot name='r'>" + '<a>' * 100000 + '</a>' * 100000 + '</robot>', 'malformed XML'),
    ('<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY a "aaaaaaaaaa"><!ENTITY b '
     '"&a;&a;&a;&a;&a;&a;&a;&a;">'
     '<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;"><!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;">]>'
     "<robot name='&d;'><link name='a'/></robot>", 'entity'),
    ("<robot name='r'>" + "<link name='a'/>" * (MAX_URDF_ELEMENTS + 1) + '</robot>', 'at most'),
    ("<robot name='r'><link name='a'><collision><geometry><box size='1 "
     "2'/></geometry></collision></link></robot>",
     'box'),
    ("<robot name='r'><link name='a'><collision><origin xyz='nan 0 0'/><geometry><sphere "
     "radius='1'/>"
     '</geometry></collision></link></robot>', 'non-finite'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent "
     "link='a'/>"
     "<child link='b'/><axis xyz='0 0 1'/><limit lower='0' upper='1'/><mimic "
     "joint='j'/></joint></robot>",
     'mimic cycle'),
    ("<robot name='r'><link name='a'/><link name='b'/><link name='c'/><joint name='j' "
     "type='revolute'>"
     "<parent link='a'/><child link='b'/><axis xyz='0 0 1'/><limit lower='0' upper='1'/></joint>"
     "<joint name='k' type='revolute'><parent link='b'/><child link='c'/><axis xyz='0 0 1'/>"
     "<limit lower='0' upper='1'/><mimic joint='j' multiplier='1e300'/></joint>"
     "<joint name='m' type='revolute'><parent link='c'/><child link='a'/><axis xyz='0 0 1'/>"
     "<limit lower='0' upper='1'/><mimic joint='k' multiplier='1e300'/></joint></robot>",
     'mimic chain gives'),
    ("<robot name='r'><link name='a'><collision><geometry><cylinder radius='0' "
     "length='1.7e308'/></geometry>"
     '</collision></link></robot>', 'larger than 1000 m'),
    ("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='prismatic'><parent "
     "link='a'/>"
     "<child link='b'/><axis xyz='1 0 0'/><limit lower='-1e300' upper='1e300'/></joint></robot>",
     'larger than 1000 m'),
    ("<robot name='r'>" + ''.join(f"<link name='l{i}'/>" for i in range(3000)) + '</robot>',
     'several root links'),
])
def test_hostile_urdf_text_is_refused(text, words):
    message = refused(HandError, Hand.from_urdf, text, match=words)
    assert len(message) < 2000


def test_oversized_urdf_text_is_refused():
    refused(HandError, Hand.from_urdf, '<robot>' + ' ' * MAX_URDF_BYTES + '</robot>',
            match='at most')


def test_long_mimic_chain_loads_promptly():
    """
    3000 joints each mimicking the one before.

    The chains are resolved in linear time (they were cubic: minutes), and the forward kinematics
    follows one link per joint.
    """
    t0 = time.monotonic()
    hand = Hand.from_urdf(_chain(3000, mimic=True))
    poses = hand.link_poses({'j0': 0.5})
    assert time.monotonic() - t0 < PROMPT_S
    assert hand.joint_names == ('j0',)
    # joint k follows q_k = q_(k-1) + 0.001, so link k+1 is rotated by the sum of the chain
    angle = sum(0.5 + 0.001 * k for k in range(3))
    c, s = np.cos(angle), np.sin(angle)
    np.testing.assert_allclose(poses['l3'][:2, :2], [[c, -s], [s, c]], atol=1e-12)


def test_long_chain_loads_promptly():
    t0 = time.monotonic()
    hand = Hand.from_urdf(_chain(3000))
    assert len(hand.joint_names) == 2999 and time.monotonic() - t0 < PROMPT_S


# ----------------------------------------------------------------------------- scene files


HOSTILE_SCENES = {
    'flow_nesting.yaml': ('a: ' + '[' * 100000 + ']' * 100000, 'nesting'),
    'map_nesting.yaml': ('a: ' + '{a: ' * 2000 + '1' + '}' * 2000, 'nesting'),
    'block_nesting.yaml': (''.join(' ' * i + 'a:\n' for i in range(200)) + ' ' * 200 + 'b\n',
                           'nested deeper'),
    'alias_bomb.yaml': ('a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, '
                        '*a, *a]\n'
                        'c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, '
                        '*c, *c, *c, *c]\n'
                        'object: {type: *d}\npose: {position: [0, 0, 0]}\n',
                        'aliases are not allowed'),
    'merge_alias.yaml': ('base: &b {type: box}\nobject: {<<: *b, dimensions: [0.02, 0.02, 0.02]}\n'
                         'pose: {position: [0, 0, 0.015]}\n', 'aliases are not allowed'),
    'python_tag.yaml': (SCENE + 'mode: !!python/object/apply:os.system [echo hi]\n',
                        'constructor'),
    'huge_int.yaml': (SCENE + 'joints: {finger0_joint1: 1' + '0' * 400 + '}\n',
                      'joints.finger0_joint1'),
    'huge_int_dims.yaml': ('object: {type: box, dimensions: [1' + '0' * 400 + ', 1, 1]}\n'
                           'pose: {position: [0, 0, 0.015]}\n', 'object'),
    'long_hand_path.yaml': (SCENE + 'hand: ' + 'h' * 5000 + '.urdf\n', "'hand'"),
    'nul_hand_path.yaml': (SCENE + 'hand: "a\\0b.urdf"\n', "'hand'"),
    'long_mesh_path.yaml': ('object: {type: mesh, file: ' + 'm' * 5000 + '.stl}\npose: {position: '
                                                                         '[0, 0, 0]}\n',
                            'object'),
    'mesh_fifo.yaml': ('object: {type: mesh, file: fifo.stl}\npose: {position: [0, 0, 0]}\n',
                       'not a regular file'),
    'mesh_billion.yaml': ('object: {type: mesh, file: billion.stl}\npose: {position: [0, 0, 0]}\n',
                          'claims 1000000000'),
    'hand_billion_mesh.yaml': (SCENE + 'hand: billion.urdf\n', 'claims 1000000000'),
    'hand_fifo.yaml': (SCENE + 'hand: fifo.urdf\n', "'hand'"),
    'timestamp.yaml': (SCENE + 'mode: 2001-12-14\n', "'mode'"),
    'huge_list.yaml': ('object: {type: box, dimensions: [' + ','.join(['1'] * 20000) + ']}\n'
                       'pose: {position: [0, 0, 0]}\n', 'expected 3 dimension(s), got 20000'),
    'many_keys.yaml': (SCENE + ''.join(f'k{i}: {i}\n' for i in range(5000)), '5000 in all'),
    'multi_document.yaml': (SCENE + '---\n' + SCENE, 'single document'),
    'not_utf8.yaml': (b'object: \xff\xfe\n', 'not UTF-8'),
    'control.yaml': ('object: \x07\n', 'not valid YAML'),
    'text_number.yaml': (SCENE + 'grid: {voxel_size: 1e-3}\n', '1.0e-3'),
}


@pytest.fixture()
def scene_dir(tmp_path) -> Path:
    for name, (content, _) in HOSTILE_SCENES.items():
        (tmp_path / name).write_bytes(content.encode() if isinstance(content, str) else content)
    os.mkfifo(tmp_path / 'fifo.stl')
    os.mkfifo(tmp_path / 'fifo.urdf')
    os.mkfifo(tmp_path / 'fifo.yaml')
    (tmp_path / 'billion.stl').write_bytes(HOSTILE_MESHES['billion.stl'][0])
    urdf_with_mesh(tmp_path, 'billion.stl').rename(tmp_path / 'billion.urdf')
    with open(tmp_path / 'huge.yaml', 'wb') as fh:
        fh.truncate(MAX_SCENE_BYTES + 1)
    return tmp_path


@pytest.mark.parametrize('name', sorted(HOSTILE_SCENES))
def test_hostile_scene_is_refused(scene_dir, name, capsys):
    words = HOSTILE_SCENES[name][1]
    refused(SceneError, load_scene, scene_dir / name, match=words)
    assert main(['check', str(scene_dir / name), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('cage-ros check: error: ') and err.count('\n') == 1, err


def test_scene_files_that_are_not_regular_files(scene_dir, capsys):
    for name, words in (('fifo.yaml', 'not a regular file'),
                        ('huge.yaml', f'larger than {MAX_SCENE_BYTES}'),
                        ('absent.yaml', 'not found'), ('.', 'not a regular file')):
        refused(SceneError, load_scene, scene_dir / name, match=words)
        assert main(['check', str(scene_dir / name), '--quiet']) == 2
        err = capsys.readouterr().err
        assert err.count('\n') == 1 and words in err, err
    refused(SceneError, load_scene, '/dev/zero', match='not a regular file')


def test_the_command_line_prints_one_line_and_no_traceback(scene_dir):
    """As a user runs it: a process, its exit status and its stderr."""
    for name in ('alias_bomb.yaml', 'mesh_billion.yaml', 'flow_nesting.yaml', 'fifo.yaml'):
        done = subprocess.run([sys.executable, '-m', 'cage_ros.tools.cli', 'check',
                               str(scene_dir / name)],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, (name, done.stderr)
        assert 'Traceback' not in done.stderr and done.stderr.count('\n') == 1, (name, done.stderr)
        assert done.stderr.startswith('cage-ros check: error: '), done.stderr


def test_an_internal_error_is_one_line_too(monkeypatch, capsys):
    import cage_ros.tools.cli as cli

    def broken(*_a, **_k):
        raise RuntimeError('something\nunexpected')

    monkeypatch.setattr(cli, 'run_scene', broken)
    monkeypatch.delenv('CAGE_ROS_DEBUG', raising=False)
    assert main(['check', 'whatever.yaml', '--quiet']) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'internal error: RuntimeError: something unexpected' in err, (
        err
    )


# ----------------------------------------------------------------------------- bags


def _copy_bag(tmp_path: Path, storage: str, name: str) -> Path:
    dest = tmp_path / name
    shutil.copytree(BAGS / f'paper_close_open_{storage}', dest)
    return dest


def _storage_file(bag: Path) -> Path:
    return next(f for f in bag.iterdir() if f.suffix in ('.db3', '.mcap'))


def _edit_metadata(bag: Path, old: str, new: str) -> None:
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    assert old in text
    meta.write_text(text.replace(old, new))


def _damaged_bags(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    out = {}
    for storage in ('sqlite3', 'mcap'):
        for frac in (0.0, 0.05, 0.5):
            bag = _copy_bag(tmp_path, storage, f'{storage}_truncated_{frac}')
            with open(_storage_file(bag), 'r+b') as fh:
                fh.truncate(int(_storage_file(bag).stat().st_size * frac))
            out[bag.name] = (bag, 'cannot read bag')
        bag = _copy_bag(tmp_path, storage, f'{storage}_garbage')
        _storage_file(bag).write_bytes(os.urandom(4096))
        out[bag.name] = (bag, 'cannot read bag')
        bag = _copy_bag(tmp_path, storage, f'{storage}_fifo')
        data = _storage_file(bag)
        data.unlink()
        os.mkfifo(data)
        out[bag.name] = (bag, 'is not a regular file')
        bag = _copy_bag(tmp_path, storage, f'{storage}_device')
        _edit_metadata(bag, f'relative_file_paths:\n  - {_storage_file(bag).name}',
                       'relative_file_paths:\n  - /dev/zero')
        out[bag.name] = (bag, 'is not a regular file')
        bag = _copy_bag(tmp_path, storage, f'{storage}_missing_file')
        _storage_file(bag).unlink()
        out[bag.name] = (bag, 'is missing')
        bag = _copy_bag(tmp_path, storage, f'{storage}_wrong_type')
        _edit_metadata(bag, 'type: sensor_msgs/msg/JointState', 'type: std_msgs/msg/String')
        out[bag.name] = (bag, 'no joint_states topic of type sensor_msgs/msg/JointState')
        bag = _copy_bag(tmp_path, storage, f'{storage}_alias_bomb')
        _edit_metadata(bag, '  custom_data:\n',
                       '  custom_data:\n    a: &a [x, x, x, x, x, x, x, x]\n'
                       '    b: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n    c: &c [*b, *b, *b, *b, '
                       '*b, *b, *b, *b]\n')
        out[bag.name] = (bag, 'aliases are not allowed')
        bag = _copy_bag(tmp_path, storage, f'{storage}_bad_yaml')
        (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: [9\n')
        out[bag.name] = (bag, 'not valid YAML')
        bag = _copy_bag(tmp_path, storage, f'{storage}_not_metadata')
        (bag / 'metadata.yaml').write_text('- 1\n- 2\n')
        out[bag.name] = (bag, 'rosbag2_bagfile_information')
        bag = _copy_bag(tmp_path, storage, f'{storage}_huge_metadata')
        with open(bag / 'metadata.yaml', 'r+b') as fh:
            fh.truncate(replay.MAX_METADATA_BYTES + 1)
        out[bag.name] = (bag, 'at most')
    return out


def test_damaged_bags_are_refused(tmp_path, capsys):
    for name, (bag, words) in _damaged_bags(tmp_path).items():
        refused(replay.BagError, replay.inspect_bag, bag, match=words)
        assert main(['replay', str(bag), '--quiet']) == 2, name
        err = capsys.readouterr().err
        assert err.startswith('cage-ros replay: error: ') and err.count('\n') == 1, (name, err)
        assert words in err, (name, err)


def test_bag_chunks_that_would_decompress_too_far_are_refused(monkeypatch):
    monkeypatch.setattr(replay, 'MAX_CHUNK_BYTES', 1000)
    refused(replay.BagError, replay.inspect_bag, BAGS / 'paper_close_open_mcap',
            match='MCAP chunk')
    assert replay.inspect_bag(BAGS / 'paper_close_open_sqlite3')  # sqlite3 has no chunks


def test_a_message_claiming_a_huge_array_is_refused(tmp_path):
    """
    A JointState whose CDR claims 2**31 names in a 40-byte message.

    Refused on decoding, nothing of that size is allocated.
    """
    pytest.importorskip('rclpy')
    import rclpy
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import get_typestore, Stores

    payload = b'\x00\x01\x00\x00' + b'\x00' * 8 + struct.pack('<I', 1) + b'\x00\x00\x00\x00' \
        + struct.pack('<I', 2**31 - 1) + b'\x00' * 16
    bag = tmp_path / 'huge_claim'
    with Writer(bag, version=9) as writer:
        conn = writer.add_connection('/joint_states', 'sensor_msgs/msg/JointState',
                                     typestore=get_typestore(Stores.ROS2_JAZZY))
        writer.write(conn, 1_000_000_000, payload)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('hostile_bag_player', context=context)
        try:
            refused(replay.BagError, replay.play, node, bag, wait_for_subscribers=0.0,
                    match='cannot be decoded as sensor_msgs/msg/JointState')
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('libyaml', [True, False], ids=['libyaml', 'pure-python'])
def test_yaml_guards_hold_with_and_without_libyaml(monkeypatch, libyaml):
    """The C parser is used when PyYAML has it; the pure-Python fallback refuses the same."""
    from cage_ros.model.scene import load_yaml_text

    if libyaml and not yaml.__with_libyaml__:
        pytest.skip('PyYAML without libyaml')
    monkeypatch.setattr(yaml, '__with_libyaml__', libyaml)
    for name in ('alias_bomb.yaml', 'merge_alias.yaml', 'flow_nesting.yaml', 'block_nesting.yaml',
                 'python_tag.yaml', 'multi_document.yaml'):
        text = HOSTILE_SCENES[name][0]
        message = refused(SceneError, load_yaml_text, text)
        assert any(w in message for w in ('alias', 'nest', 'constructor',
                                          'single document')), message
    assert load_yaml_text(SCENE) == {'object': {'type': 'box', 'dimensions': [0.02, 0.02, 0.02]},
                                     'pose': {'position': [0, 0, 0.015]}}
    assert load_yaml_text('') is None
