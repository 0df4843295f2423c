"""What a full ROS install gets (issue 8): the parameter files, the launch file, the RViz
config and their installation through setup.py.

`launch` is not installable here, so the launch file is checked as Python source (it parses,
starts `cage_ros`/`cage_node`, and names files that exist); the parameter files are loaded
into a real in-process `CageNode`, both the way `launch` does it (`--params-file`) and as
`parameter_overrides`.
"""

import ast
import runpy
import sys
from pathlib import Path

import pytest
import yaml

from node_harness import graph, watchdog  # noqa: F401  (watchdog: autouse fixture)

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "config").glob("*.yaml"))
LAUNCH = ROOT / "launch" / "cage.launch.py"
RVIZ = ROOT / "rviz" / "cage.rviz"


def load_params(path):
    data = yaml.safe_load(path.read_text())
    assert list(data) == ["cage_node"], f"{path.name}: one node, cage_node"
    assert list(data["cage_node"]) == ["ros__parameters"]
    return data["cage_node"]["ros__parameters"]


def test_there_is_a_parameter_file_per_example():
    names = {p.name for p in CONFIGS}
    assert "paper_hand.yaml" in names and "paper_cube_15mm.yaml" in names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_parameter_file_names_only_node_parameters(path):
    from cage_ros.node import PARAMETER_NAMES

    params = load_params(path)
    unknown = set(params) - set(PARAMETER_NAMES)
    assert not unknown, f"{path.name}: not parameters of cage_node: {sorted(unknown)}"
    assert set(params) == set(PARAMETER_NAMES), "every parameter listed, so the file documents them all"


def _node_values(node, names):
    return {name: node.get_parameter(name).value for name in names}


def _same(a, b):
    if isinstance(a, (list, tuple)) or hasattr(a, "tolist"):
        return [float(x) for x in a] == pytest.approx([float(x) for x in b])
    if isinstance(a, float) or isinstance(b, float):
        return float(a) == pytest.approx(float(b))
    return a == b


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_parameter_file_loads_into_the_node(path):
    """`--params-file` (what `launch` passes) and `parameter_overrides` both give a node whose
    parameters and configuration are the file's."""
    from rclpy.parameter import Parameter

    from cage_ros.node import CageNode

    params = load_params(path)
    with graph(threads=4) as g:
        node = g.add(CageNode("cage_node", context=g.context,
                              cli_args=["--ros-args", "--params-file", str(path)]))
        got = _node_values(node, params)
        for name, value in params.items():
            assert _same(got[name], value), f"{name}: node has {got[name]!r}, file says {value!r}"
        cfg = node.config
        assert cfg.hand.name and cfg.base_frame == "hand_base"
        assert list(cfg.obj.dimensions) == pytest.approx(params["object_dimensions"])
        assert cfg.grid.orientations == params["orientation_samples"]
        assert cfg.mode == params["mode"]

        overrides = [Parameter(k, value=v) for k, v in params.items()]
        node2 = g.add(CageNode("cage_node_overrides", context=g.context, parameter_overrides=overrides))
        got2 = _node_values(node2, params)
        for name, value in params.items():
            assert _same(got2[name], value), name


def _launch_tree():
    source = LAUNCH.read_text()
    return source, ast.parse(source, filename=str(LAUNCH))


def _string_constants(tree):
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def test_launch_file_parses_and_starts_cage_node():
    _source, tree = _launch_tree()
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in funcs
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert {"LaunchDescription", "Node", "FindPackageShare"} <= imported
    nodes = [c for c in ast.walk(tree) if isinstance(c, ast.Call) and getattr(c.func, "id", "") == "Node"]
    kwargs = [{k.arg: k.value for k in c.keywords} for c in nodes]
    cage = [k for k in kwargs if isinstance(k.get("executable"), ast.Constant)
            and k["executable"].value == "cage_node"]
    assert len(cage) == 1, "one cage_node"
    assert "parameters" in cage[0] and "remappings" in cage[0]
    # the package and executable exist: cage_node is a console script of this package
    setup_source = (ROOT / "setup.py").read_text()
    assert "cage_node = cage_ros.node:main" in setup_source
    consts = _string_constants(tree)
    assert "cage_ros" in consts


def test_launch_file_names_existing_files():
    """Every (directory, file) tuple the launch file joins onto the package share exists here."""
    _source, tree = _launch_tree()
    pairs = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple) and len(node.elts) == 2 and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            pairs.append(tuple(e.value for e in node.elts))
    assert ("config", "paper_hand.yaml") in pairs and ("rviz", "cage.rviz") in pairs
    for sub, name in pairs:
        assert (ROOT / sub / name).is_file(), f"{sub}/{name} named by the launch file is missing"


def test_setup_installs_launch_config_and_rviz(monkeypatch):
    """setup.py's data_files put them where FindPackageShare('cage_ros') looks."""
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: captured.update(kw))
    monkeypatch.setattr(sys, "argv", ["setup.py"])
    runpy.run_path(str(ROOT / "setup.py"))
    installed = {f"{dest}/{Path(f).name}" for dest, files in captured["data_files"] for f in files}
    assert "share/cage_ros/launch/cage.launch.py" in installed
    assert "share/cage_ros/config/paper_hand.yaml" in installed
    assert "share/cage_ros/config/paper_cube_15mm.yaml" in installed
    assert "share/cage_ros/rviz/cage.rviz" in installed


def test_rviz_config_shows_the_markers_in_the_hand_frame():
    from cage_ros.hand import Hand

    data = yaml.safe_load(RVIZ.read_text())
    vm = data["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == Hand.paper().base_frame == "hand_base"
    markers = [d for d in vm["Displays"] if d["Class"] == "rviz_default_plugins/MarkerArray"]
    assert len(markers) == 1
    topic = markers[0]["Topic"]
    assert topic["Value"] == "/cage_node/markers"
    # the node publishes markers as latest state (transient local): RViz must ask the same
    assert topic["Durability Policy"] == "Transient Local" and topic["Reliability Policy"] == "Reliable"
    assert set(markers[0]["Namespaces"]) == {"hand", "object", "caged_region", "escape_path"}
