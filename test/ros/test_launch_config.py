"""
What a full ROS install gets (issue 8).

The parameter files, the launch file, the RViz config and their installation through setup.py.

`launch` is not installable here, so the launch file is checked as Python source (it parses,
starts `cage_ros`/`cage_node`, and names files that exist); the parameter files are loaded
into a real in-process `CageNode`, both the way `launch` does it (`--params-file`) and as
`parameter_overrides`.
"""

import ast
from pathlib import Path
import runpy
import sys

from node_harness import graph, watchdog  # noqa: F401  (watchdog: autouse fixture)
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / 'config').glob('*.yaml'))
LAUNCH = ROOT / 'launch' / 'cage.launch.py'
RVIZ = ROOT / 'rviz' / 'cage.rviz'


def load_params(path):
    data = yaml.safe_load(path.read_text())
    assert list(data) == ['cage_node'], f'{path.name}: one node, cage_node'
    assert list(data['cage_node']) == ['ros__parameters']
    return data['cage_node']['ros__parameters']


def test_there_is_a_parameter_file_per_example():
    names = {p.name for p in CONFIGS}
    assert 'paper_hand.yaml' in names and 'paper_cube_15mm.yaml' in names


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.name)
def test_parameter_file_names_only_node_parameters(path):
    from cage_ros.ros.node import PARAMETER_NAMES

    params = load_params(path)
    unknown = set(params) - set(PARAMETER_NAMES)
    assert not unknown, f'{path.name}: not parameters of cage_node: {sorted(unknown)}'
    assert set(params) == set(PARAMETER_NAMES), (
        'every parameter listed, so the file documents them all'
    )


def _node_values(node, names):
    return {name: node.get_parameter(name).value for name in names}


def _same(a, b):
    if isinstance(a, (list, tuple)) or hasattr(a, 'tolist'):
        return [float(x) for x in a] == pytest.approx([float(x) for x in b])
    if isinstance(a, float) or isinstance(b, float):
        return float(a) == pytest.approx(float(b))
    return a == b


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.name)
def test_parameter_file_loads_into_the_node(path):
    """
    A parameters file and parameter overrides give the file's configuration.

    `--params-file` (what `launch` passes) and `parameter_overrides` both give a node whose
    parameters and configuration are the file's.
    """
    from cage_ros.ros.node import CageNode
    from rclpy.parameter import Parameter

    params = load_params(path)
    with graph(threads=4) as g:
        node = g.add(CageNode('cage_node', context=g.context,
                              cli_args=['--ros-args', '--params-file', str(path)]))
        got = _node_values(node, params)
        for name, value in params.items():
            assert _same(got[name], value), f'{name}: node has {got[name]!r}, file says {value!r}'
        cfg = node.config
        assert cfg.hand.name and cfg.base_frame == 'hand_base'
        assert list(cfg.obj.dimensions) == pytest.approx(params['object_dimensions'])
        assert cfg.grid.orientations == params['orientation_samples']
        assert cfg.mode == params['mode']

        overrides = [Parameter(k, value=v) for k, v in params.items()]
        node2 = g.add(CageNode('cage_node_overrides', context=g.context,
                               parameter_overrides=overrides))
        got2 = _node_values(node2, params)
        for name, value in params.items():
            assert _same(got2[name], value), name


def _launch_tree():
    source = LAUNCH.read_text()
    return source, ast.parse(source, filename=str(LAUNCH))


def _string_constants(tree):
    return [
        n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
    ]


def test_launch_file_parses_and_starts_cage_node():
    _source, tree = _launch_tree()
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in funcs
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert {'LaunchDescription', 'Node', 'FindPackageShare'} <= imported
    nodes = [
        c
        for c in ast.walk(tree)
        if isinstance(c, ast.Call) and getattr(c.func, 'id', '') == 'Node'
    ]
    kwargs = [{k.arg: k.value for k in c.keywords} for c in nodes]
    cage = [k for k in kwargs if isinstance(k.get('executable'), ast.Constant)
            and k['executable'].value == 'cage_node']
    assert len(cage) == 1, 'one cage_node'
    assert 'parameters' in cage[0] and 'remappings' in cage[0]
    # the package and executable exist: cage_node is a console script of this package
    setup_source = (ROOT / 'setup.py').read_text()
    assert 'cage_node = cage_ros.ros.node:main' in setup_source
    consts = _string_constants(tree)
    assert 'cage_ros' in consts


def test_launch_file_names_existing_files():
    """Every (directory, file) tuple the launch file joins onto the package share exists here."""
    _source, tree = _launch_tree()
    pairs = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple) and len(node.elts) == 2 and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            pairs.append(tuple(e.value for e in node.elts))
    assert ('config', 'paper_hand.yaml') in pairs and ('rviz', 'cage.rviz') in pairs
    for sub, name in pairs:
        assert (ROOT / sub / name).is_file(), f'{sub}/{name} named by the launch file is missing'


def test_setup_installs_launch_config_and_rviz(monkeypatch):
    """setup.py's data_files put them where FindPackageShare('cage_ros') looks."""
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kw: captured.update(kw))
    monkeypatch.setattr(sys, 'argv', ['setup.py'])
    runpy.run_path(str(ROOT / 'setup.py'))
    installed = {f'{dest}/{Path(f).name}' for dest, files in captured['data_files'] for f in files}
    assert 'share/cage_ros/launch/cage.launch.py' in installed
    assert 'share/cage_ros/config/paper_hand.yaml' in installed
    assert 'share/cage_ros/config/paper_cube_15mm.yaml' in installed
    assert 'share/cage_ros/rviz/cage.rviz' in installed


def test_rviz_config_shows_the_markers_in_the_hand_frame():
    from cage_ros.model.hand import Hand

    data = yaml.safe_load(RVIZ.read_text())
    vm = data['Visualization Manager']
    assert vm['Global Options']['Fixed Frame'] == Hand.paper().base_frame == 'hand_base'
    markers = [d for d in vm['Displays'] if d['Class'] == 'rviz_default_plugins/MarkerArray']
    assert len(markers) == 1
    topic = markers[0]['Topic']
    assert topic['Value'] == '/cage_node/markers'
    # the node publishes markers as latest state (transient local): RViz must ask the same
    assert (
        topic['Durability Policy'] == 'Transient Local'
        and topic['Reliability Policy'] == 'Reliable'
    )
    assert set(markers[0]['Namespaces']) == {'hand', 'object', 'caged_region', 'escape_path'}


# ---------------------------------------------------------------- issue 15: launch by package name


def test_the_set_up_venv_registers_the_package_with_files_where_ros2launch_looks():
    """
    The launch file and the node executable are installed as real files.

    `ros2 launch cage_ros cage.launch.py` finds the file by walking the package's share
    folder with os.walk (ros2launch's get_share_file_path_from_package), which does not enter
    linked folders; launch_ros starts `<prefix>/lib/cage_ros/cage_node`.  `make setup`
    (which `make test` runs first) must leave real files there, equal to the sources.
    """
    import os

    from ament_index_python.packages import get_package_share_directory
    from cage_ros.ros.launch_support import find_node_executable

    share = Path(get_package_share_directory('cage_ros'))
    found = [Path(d) / f for d, _dirs, files in os.walk(share) for f in files if f == LAUNCH.name]
    assert found == [share / 'launch' / LAUNCH.name], found
    linked = [str(p) for p in share.rglob('*') if p.is_symlink()]
    assert not linked, f'links in {share} (os.walk does not follow linked folders): {linked}'
    for sub, name in [('launch', LAUNCH.name), ('config', 'paper_hand.yaml'),
                      ('config', 'paper_cube_15mm.yaml'), ('rviz',
                                                           'cage.rviz'), ('.', 'package.xml')]:
        installed = share / sub / name
        assert installed.is_file() and not installed.is_symlink(), f'{installed} is not a file'
        assert installed.read_bytes() == (ROOT / sub / name).read_bytes(), \
            f'{installed} differs from the source: run `make setup`'
    exe = find_node_executable('cage_ros', 'cage_node')
    assert exe is not None and not Path(exe).is_symlink(), exe


def _fake_prefix(tmp_path, with_rviz: bool) -> Path:
    """Return an ament prefix that has (or lacks) the package rviz2 with its executable."""
    prefix = tmp_path / ('with_rviz' if with_rviz else 'without_rviz')
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    if with_rviz:
        (index / 'rviz2').write_text('')
        exe = prefix / 'lib' / 'rviz2' / 'rviz2'
        exe.parent.mkdir(parents=True)
        exe.write_text('#!/bin/sh\n')
        exe.chmod(0o755)
    return prefix


@pytest.mark.parametrize('with_rviz', [True, False], ids=['rviz2 installed', 'rviz2 missing'])
def test_find_node_executable_finds_what_launch_ros_would_start(tmp_path, monkeypatch, with_rviz):
    from cage_ros.ros.launch_support import find_node_executable

    prefix = _fake_prefix(tmp_path, with_rviz)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    got = find_node_executable('rviz2', 'rviz2')
    assert got == (str(prefix / 'lib' / 'rviz2' / 'rviz2') if with_rviz else None)
    if with_rviz:  # not executable: launch_ros could not start it either
        Path(got).chmod(0o644)
        assert find_node_executable('rviz2', 'rviz2') is None


class _Recorded:
    """A stand-in for a launch / launch_ros class: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Recorded):

    def perform(self, context):
        return context.launch_configurations[self.args[0]]


def _fake_launch_modules():
    """
    Modules named as the launch file imports them.

    Whose classes record what the launch file asks for (the `launch` library itself is not
    installable from PyPI here).
    """
    import types

    def evaluate_condition_expression(context, expression):  # launch's rule: true/1, false/0
        text = ''.join(e.perform(context) for e in expression).strip().lower()
        if text in ('true', '1'):
            return True
        if text in ('false', '0'):
            return False
        raise ValueError(f'invalid condition expression {text!r}')

    names = {
        'launch': {'LaunchDescription': type('LaunchDescription', (_Recorded,), {})},
        'launch.actions': {n: type(n, (_Recorded,), {}) for n in
                           ('DeclareLaunchArgument', 'LogInfo', 'OpaqueFunction', 'Shutdown')},
        'launch.conditions': {'evaluate_condition_expression': evaluate_condition_expression},
        'launch.substitutions': {'LaunchConfiguration': _LaunchConfiguration,
                                 'PathJoinSubstitution': type('PathJoinSubstitution', (_Recorded,),
                                                              {})},
        'launch_ros.actions': {'Node': type('Node', (_Recorded,), {})},
        'launch_ros.substitutions': {'FindPackageShare': type('FindPackageShare', (_Recorded,),
                                                              {})},
        'launch_ros': {},
    }
    modules = {}
    for name, attrs in names.items():
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        modules[name] = mod
    return modules


@pytest.mark.parametrize('rviz_arg, with_rviz, expect', [
    ('false', True, 'no rviz'), ('true', True, 'rviz'), ('True', False, 'log line'),
    ('1', False, 'log line'),
])
def test_launch_file_starts_rviz_only_when_it_can_be_found(tmp_path, monkeypatch, rviz_arg,
                                                           with_rviz, expect):
    """
    Issue 15, item 6.

    `rviz:=true` without rviz2 used to abort the launch and leave cage_node running. Now RViz is
    decided before cage_node starts, a missing rviz2 is one log line, and either process exiting
    shuts the launch down.
    """
    import types

    from cage_ros.ros.launch_support import rviz_missing_message

    for name, mod in _fake_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(_fake_prefix(tmp_path, with_rviz)))
    description = runpy.run_path(str(LAUNCH))['generate_launch_description']()
    entities = description.args[0]
    kinds = [type(e).__name__ for e in entities]
    assert kinds == ['DeclareLaunchArgument'] * 3 + ['OpaqueFunction', 'Node'], kinds
    assert [e.args[0] for e in entities[:3]] == ['params_file', 'joint_states', 'rviz']
    cage = entities[4]
    assert (cage.kwargs['package'], cage.kwargs['executable']) == ('cage_ros', 'cage_node')
    assert type(cage.kwargs['on_exit']).__name__ == 'Shutdown'

    opaque = entities[3]
    context = types.SimpleNamespace(launch_configurations={'rviz': rviz_arg})
    started = opaque.kwargs['function'](context, *opaque.kwargs.get('args', []))
    if expect == 'no rviz':
        assert started == []
    elif expect == 'log line':
        assert [type(a).__name__ for a in started] == ['LogInfo']
        assert started[0].kwargs['msg'] == rviz_missing_message()
        assert 'RViz was not found' in started[0].kwargs['msg']
    else:
        (rviz,) = started
        assert type(rviz).__name__ == 'Node'
        assert (rviz.kwargs['package'], rviz.kwargs['executable']) == ('rviz2', 'rviz2')
        assert rviz.kwargs['arguments'][0] == '-d'
        assert rviz.kwargs['arguments'][1].args[0][1:] == ['rviz', 'cage.rviz']
        assert type(rviz.kwargs['on_exit']).__name__ == 'Shutdown'
    with pytest.raises(ValueError, match='invalid condition'):
        opaque.kwargs['function'](types.SimpleNamespace(launch_configurations={'rviz': 'yes'}),
                                  *opaque.kwargs.get('args', []))
