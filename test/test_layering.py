"""
The package layout is layered and free of import cycles (read from the source with ast).

Layers, lowest first: ``cage_ros.engine`` < ``cage_ros.model`` < ``cage_ros.api`` (and the
package's ``__init__``) < ``cage_ros.monitor`` < ``cage_ros.ros`` < ``cage_ros.tools``.  A
module may import its own layer and the layers below it, never one above; every import
counts, also one inside a function.  The engine, the model, the API and the monitor import no
ROS module.  The imports that run when
a module is imported (those outside function bodies) form no cycle, and neither do all the
imports together, except the few function-level cycles inside one layer listed in
:data:`KNOWN_LAZY_CYCLES` (to be removed; the list may only shrink).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / 'cage_ros'

LAYERS = {'engine': 0, 'model': 1, 'api': 2, 'monitor': 3, 'ros': 4, 'tools': 5}
#: the rank of the package's own ``cage_ros/__init__.py`` (it imports the API lazily)
ROOT_RANK = LAYERS['api']
#: top-level packages a module below ``cage_ros.ros`` must not import
ROS_MODULES = ('rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'cage_ros_interfaces', 'tf2_ros',
               'builtin_interfaces', 'rcl_interfaces', 'ament_index_python', 'launch',
               'launch_ros')

#: function-level import cycles inside one layer that are still there (each a set of modules);
#: the test fails on any other cycle, and when one of these is gone (remove it here then)
KNOWN_LAZY_CYCLES: list[set[str]] = []


def module_files(package_dir: Path) -> dict[str, Path]:
    """
    Return ``{module name: file}`` of every Python module of the package and its C extensions.

    (``name.c`` built into module ``name``, see setup.py.)
    """
    out = {}
    for path in sorted(package_dir.rglob('*')):
        if path.suffix not in ('.py', '.c') or 'data' in path.relative_to(package_dir).parts:
            continue
        parts = list(path.relative_to(package_dir.parent).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        out['.'.join(parts)] = path
    return out


def _imports(path: Path, name: str, modules: dict) -> list[tuple[str, bool, int]]:
    """
    Return ``(imported module, runs at import time, line)`` of every import in one module.

    The cage_ros modules it names, and any other top-level package as its bare name.
    """
    if path.suffix != '.py':
        return []
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found = []

    def resolve(module: str, names) -> list[str]:
        out = []
        for alias in names:
            if f'{module}.{alias}' in modules:
                out.append(f'{module}.{alias}')  # from package import submodule
            else:
                out.append(module)
        return out

    def visit(node, eager: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                for alias in child.names:
                    target = alias.name
                    while target not in modules and '.' in target:
                        target = target.rpartition('.')[0]
                    found.append((target if target in modules else alias.name.split('.')[0],
                                  eager, child.lineno))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split('.')
                    base = base[:len(base) - child.level + 1]
                    module = '.'.join(base + ([child.module] if child.module else []))
                else:
                    module = child.module
                if module == 'cage_ros' or module.startswith('cage_ros.'):
                    for target in resolve(module, [a.name for a in child.names]):
                        found.append((target, eager, child.lineno))
                else:
                    found.append((module.split('.')[0], eager, child.lineno))
            visit(child, eager and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                          ast.Lambda)))

    visit(tree, True)
    return found


def import_graph(package_dir: Path):
    """
    ``(modules, edges)``.

    Edges ``(importer, imported, eager, line)`` between modules of the package, and ``(importer,
    top-level package, eager, line)`` for other imports.
    """
    modules = module_files(package_dir)
    edges = []
    for name, path in modules.items():
        for target, eager, line in _imports(path, name, modules):
            if target != name:
                edges.append((name, target, eager, line))
    return modules, edges


def rank(module: str) -> int:
    parts = module.split('.')
    if len(parts) == 1:
        return ROOT_RANK
    try:
        return LAYERS[parts[1]]
    except KeyError:
        raise AssertionError(f'{module} belongs to no layer: put it into one of '
                             f'{sorted(LAYERS)} (or add a layer to '
                             'test/test_layering.py)') from None


def upward_imports(package_dir: Path) -> list[str]:
    modules, edges = import_graph(package_dir)
    bad = []
    for a, b, _eager, line in edges:
        if b in modules:
            if rank(b) > rank(a):
                bad.append(f'{modules[a].relative_to(package_dir.parent)}:{line}: {a} imports {b} '
                           '(a layer above)')
        elif rank(a) < LAYERS['ros'] and (b in ROS_MODULES or b.endswith('_msgs')):
            bad.append(f'{modules[a].relative_to(package_dir.parent)}:{line}: {a} imports ROS '
                       f'({b})')
    return bad


def cycles(package_dir: Path, eager_only: bool) -> list[set[str]]:
    """Return the strongly connected components (more than one module) of the import graph."""
    modules, edges = import_graph(package_dir)
    graph = {m: set() for m in modules}
    for a, b, eager, _line in edges:
        if b in modules and (eager or not eager_only):
            graph[a].add(b)
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def connect(v):  # Tarjan's algorithm (the graph is small: recursion is fine)
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


# ----------------------------------------------------------------------------- the package

def test_every_module_is_in_a_layer():
    modules = module_files(PACKAGE_DIR)
    assert 'cage_ros.engine.query' in modules and 'cage_ros.engine._kernels' in modules
    for name in modules:
        rank(name)


def test_no_import_runs_upward():
    assert upward_imports(PACKAGE_DIR) == []


def test_no_cycle_among_the_imports_that_run_at_import_time():
    assert cycles(PACKAGE_DIR, eager_only=True) == []


def test_no_cycle_but_the_known_function_level_ones():
    found = cycles(PACKAGE_DIR, eager_only=False)
    new = [sorted(c) for c in found if c not in KNOWN_LAZY_CYCLES]
    gone = [sorted(c) for c in KNOWN_LAZY_CYCLES if c not in found]
    assert new == [], f'new import cycles: {new}'
    assert gone == [], f'cycles gone (remove them from KNOWN_LAZY_CYCLES): {gone}'
    for c in found:  # a remaining cycle stays inside one layer
        assert len({rank(m) for m in c}) == 1, c


def test_the_checker_and_the_cli_cycles_are_gone():
    """
    Issue 16.

    Certify imported the result types from checker, which imported certify; render imported cli's
    progress bar and run_scene, and cli imported render.
    """
    _modules, edges = import_graph(PACKAGE_DIR)
    pairs = {(a, b) for a, b, _e, _l in edges}
    assert ('cage_ros.engine.certify', 'cage_ros.engine.query') not in pairs
    assert ('cage_ros.tools.render', 'cage_ros.tools.cli') not in pairs
    assert ('cage_ros.engine.query', 'cage_ros.engine.certify') in pairs  # the control
    assert ('cage_ros.tools.cli', 'cage_ros.tools.render') in pairs


# ------------------------------------------------------------------------- the checks themselves

def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / 'cage_ros'
    for rel, text in {'__init__.py': '', 'engine/__init__.py': '', 'ros/__init__.py': '',
                      'tools/__init__.py': '', **files}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


@pytest.mark.parametrize('line', ['from ..tools import cli', 'from ..ros.node import X',
                                  'import cage_ros.tools.cli', 'from cage_ros.ros import node',
                                  'import rclpy', 'from sensor_msgs.msg import JointState'])
def test_an_upward_import_is_found_also_inside_a_function(tmp_path, line):
    root = _package(tmp_path, {'engine/geometry.py': f'def f():\n    {line}\n',
                               'tools/cli.py': '', 'ros/node.py': 'X = 1\n'})
    bad = upward_imports(root)
    assert (
        len(bad) == 1
        and 'cage_ros/engine/geometry.py:2: cage_ros.engine.geometry imports' in bad[0]
    ), bad


def test_a_downward_import_is_fine(tmp_path):
    root = _package(tmp_path,
                    {'engine/geometry.py': '', 'ros/node.py': 'from ..engine import geometry\n',
                     'tools/cli.py': 'import rclpy\nfrom ..ros.node import f\n'})
    assert upward_imports(root) == []


def test_a_cycle_is_found(tmp_path):
    root = _package(tmp_path,
                    {'engine/a.py': 'from . import b\n',
                     'engine/b.py': 'def f():\n    from .a import g\n',
                     'engine/c.py': 'from .a import x\n'})
    assert cycles(root, eager_only=True) == []
    assert cycles(root, eager_only=False) == [{'cage_ros.engine.a', 'cage_ros.engine.b'}]
