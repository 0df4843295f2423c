"""Scene files and `cage-ros check`: the schema, the examples, and the errors users see."""

import json
import subprocess
import sys

from cage_ros.model.scene import load_scene, parse_scene, SceneError
from cage_ros.tools.cli import EXAMPLES, main
import numpy as np
import pytest

CUBE20 = EXAMPLES / 'paper_cube_20mm.yaml'
CUBE15 = EXAMPLES / 'paper_cube_15mm.yaml'


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'cage_ros.tools.cli', *map(str, args)],
                          capture_output=True,
                          text=True, timeout=timeout)


def test_examples_parse():
    for path in (CUBE20, CUBE15):
        scene = load_scene(path)
        assert scene.hand.name and scene.obj.kind == 'box'
        assert scene.position == pytest.approx([0.0, 0.0, 0.015])
        assert scene.grid.orientations == 576 and scene.grid.voxel_size == 0.001


@pytest.mark.parametrize('scene,verdict', [(CUBE20, 'CAGED'), (CUBE15, 'ESCAPES')])
def test_check_json_answers_the_paper_cases(scene, verdict):
    proc = run_cli('check', scene, '--json', '--mode', 'nominal')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ('verdict', 'certified', 'free_components', 'orientation_samples', 'voxel_size',
                'caged_volume', 'escape_path', 'compute_time'):
        assert key in out, key
    assert out['verdict'] == verdict
    assert out['voxel_size'] == 0.001 and isinstance(out['escape_path'], list)


def test_check_human_summary(capsys):
    assert main(['check', str(CUBE20), '--mode', 'nominal', '--quiet']) == 0
    text = capsys.readouterr().out
    assert 'verdict: CAGED' in text and 'free components:' in text


def write(tmp_path, text, name='scene.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize('text,key', [
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\n', 'pose'),
    ('pose: {position: [0, 0, 0.015]}\n', 'object'),
    ('object: {type: box, dimensions: [0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n', 'object'),
    ('object: {type: box, dimensions: [0.02, 0.02, -1]}\npose: {position: [0, 0, 0.015]}\n',
     'object'),
    ('object: {type: prism, dimensions: [1]}\npose: {position: [0, 0, 0.015]}\n', 'object'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0]}\n',
     'pose.position'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015], '
     'orientation: [0, 0, 0, 2]}\n', 'pose.orientation'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'grid: {orientations: 100}\n', 'grid.orientations'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'grid: {voxel_size: 0}\n', 'grid.voxel_size'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'grid: {voxels: 3}\n', 'voxels'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'joints: {finger9_joint1: 0.1}\n', 'joints'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'joints: {finger0_joint1: .nan}\n', 'joints.finger0_joint1'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'mode: guess\n', 'mode'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, 0.015]}\n'
     'hand: missing.urdf\n', 'hand'),
    ('object: {type: mesh, file: nothing.stl}\npose: {position: [0, 0, 0.015]}\n', 'object'),
    ('colour: red\nobject: {type: box, dimensions: [0.02, 0.02, 0.02]}\npose: {position: [0, 0, '
     '0]}\n',
     'colour'),
    ('- just\n- a list\n', 'mapping'),
    ('object: {type: box, dimensions: [0.02, 0.02, 0.02]\n', 'YAML'),
])
def test_bad_scene_names_the_offending_key(tmp_path, text, key):
    path = write(tmp_path, text)
    with pytest.raises(SceneError, match=key.replace('.', r'\.')):
        load_scene(path)
    proc = run_cli('check', path)
    assert proc.returncode == 2
    assert key in proc.stderr and 'Traceback' not in proc.stderr


def test_yaml_alias_bomb_is_refused(tmp_path):
    bomb = 'a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n' \
           'c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\nobject: *c\npose: {position: [0, 0, 0]}\n'
    with pytest.raises(SceneError, match='alias'):
        load_scene(write(tmp_path, bomb))


def test_empty_and_missing_files(tmp_path):
    with pytest.raises(SceneError, match='mapping'):
        load_scene(write(tmp_path, ''))
    with pytest.raises(SceneError, match='not found'):
        load_scene(tmp_path / 'absent.yaml')
    assert run_cli('check', tmp_path / 'absent.yaml').returncode == 2


def test_paths_are_relative_to_the_scene_file(tmp_path):
    import trimesh

    sub = tmp_path / 'parts'
    sub.mkdir()
    trimesh.creation.box(extents=[0.02, 0.02, 0.02]).export(sub / 'cube.stl')
    scene = write(sub, 'object: {type: mesh, file: cube.stl}\npose: {position: [0, 0, 0.015]}\n'
                       'grid: {voxel_size: 0.002, orientations: 72}\nmode: nominal\n')
    s = load_scene(scene)
    assert s.obj.kind == 'mesh' and s.obj.circumradius == pytest.approx(0.01 * np.sqrt(3))
    proc = run_cli('check', scene, '--json')
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['verdict'] in ('CAGED', 'UNCERTAIN')


def test_joints_override_defaults():
    data = {'object': {'type': 'sphere', 'dimensions': [0.005]},
            'pose': {'position': [0, 0, 0.015]},
            'joints': {'finger0_joint1': 0.0}}
    s = parse_scene(data)
    default, moved = s.hand.geometry(), s.geometry()
    links = default.piece_links
    for piece_d, piece_m, link in zip(default.pieces, moved.pieces, links):
        same = np.allclose(piece_d.vertices, piece_m.vertices)
        # finger 0 (all its links follow joint 1) moved; every other piece stayed
        assert same != link.startswith('finger0_'), link


def test_help_exits_zero():
    proc = run_cli('--help')
    assert proc.returncode == 0 and 'check' in proc.stdout


def test_the_engine_imports_no_ros():
    """The core is plain numpy/scipy: importing it (and running a check) loads no rclpy."""
    code = ('import sys\n'
            'from cage_ros.engine import certify, cobstacle, connectivity, escape, geometry, '
            'nominal, '
            'objects, orientations, parallel, query, result\n'
            'from cage_ros.model import hand, scene\n'
            'from cage_ros.tools import cli\n'
            'from cage_ros.tools.cli import main\n'
            f"main(['check', {str(CUBE20)!r}, '--quiet'])\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'rosidl_runtime_py', 'cage_ros_interfaces', 'sensor_msgs'))\n"
            'assert not bad, bad\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr + proc.stdout
