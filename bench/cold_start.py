"""
Cold start: what a fresh ``cage-ros check`` process costs (issue 12, item 6).

    .venv/bin/python bench/cold_start.py            # 7 repeats
    .venv/bin/python bench/cold_start.py --repeats 15

Every figure is the wall time of a NEW process, measured from outside (the median of the
repeats, which are interleaved so that a change in the machine's load hits every row
alike).  Rows:

* ``python -c pass`` — the interpreter alone (with the venv's start-up hooks): the floor;
* ``import cage_ros.engine.query`` — the engine's imports;
* ``cage-ros check <scene>`` for the paper's 20 mm (CAGED) and 15 mm (ESCAPES) cubes;

then one fresh process per scene that reports where its time went (imports, loading the
scene and hand, the check itself, which heavy modules were loaded), and what the two
things the caches replace would cost in that process: parsing the paper hand's URDF
(yourdfpy, which imports trimesh) and building the cube-reduced 576 orientation hull.
Times are wall-clock on a shared machine: compare rows of one run, not runs.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PY = sys.executable
EXAMPLES = ROOT / 'cage_ros' / 'data' / 'examples'
SCENES = {'20 mm': EXAMPLES / 'paper_cube_20mm.yaml', '15 mm': EXAMPLES / 'paper_cube_15mm.yaml'}
HEAVY = ('yourdfpy', 'trimesh', 'lxml', 'scipy.spatial', 'scipy.ndimage', 'matplotlib', 'rclpy')
#: the target of issue 12 for a fresh check of either scene
TARGET_S = 0.5


def _cli() -> list[str]:
    script = Path(PY).parent / 'cage-ros'
    return [str(script)] if script.exists() else [PY, '-m', 'cage_ros.tools.cli']


def commands() -> dict[str, list[str]]:
    out = {'python -c pass': [PY, '-c', 'pass'],
           'import cage_ros.engine.query': [PY, '-c', 'import cage_ros.engine.query']}
    for name, path in SCENES.items():
        out[f'cage-ros check {name}'] = _cli() + ['check', str(path), '--quiet']
    return out


#: every command runs in an empty folder: ``python -c`` puts the working directory first on
#: sys.path, which must not pick a ``cage_ros`` folder that happens to be there
_NEUTRAL_CWD = None


def _env() -> dict:
    """
    Return the children's environment.

    As the caller's, but with byte-code caching on (an installed package has its ``.pyc`` files;
    ``PYTHONDONTWRITEBYTECODE`` in a developer's shell would make every fresh process compile every
    module, ≈ 0.15 s here).
    """
    env = dict(os.environ)
    env.pop('PYTHONDONTWRITEBYTECODE', None)
    return env


def wall(cmd: list[str]) -> float:
    global _NEUTRAL_CWD
    if _NEUTRAL_CWD is None:
        import tempfile

        _NEUTRAL_CWD = tempfile.mkdtemp(prefix='cage_cold_cwd_')
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          timeout=600,
                          cwd=_NEUTRAL_CWD, env=_env())
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[-300:]}")
    return dt


def phases(scene: str) -> dict:
    """Run in a fresh process: time each phase of one check, then the avoided work."""
    t0 = time.perf_counter()
    import numpy  # noqa: F401

    t_numpy = time.perf_counter()
    from cage_ros.engine.query import check_cage
    from cage_ros.model.scene import load_scene

    t_imports = time.perf_counter()
    s = load_scene(scene)
    t_scene = time.perf_counter()
    r = check_cage(s.geometry(), s.obj, s.position, s.orientation, grid=s.grid, mode=s.mode)
    t_check = time.perf_counter()
    loaded = [m for m in HEAVY if m in sys.modules]
    out = {'numpy_s': t_numpy - t0, 'engine_imports_s': t_imports - t_numpy,
           'scene_and_hand_s': t_scene - t_imports, 'check_s': t_check - t_scene,
           'compute_time_s': r.compute_time, 'verdict': r.verdict.name, 'loaded': loaded}
    # what the caches avoid, measured after the fact in this same process
    from cage_ros.engine import orientations as o
    from cage_ros.model.hand import Hand, PAPER_HAND_URDF

    t = time.perf_counter()
    import scipy.spatial  # noqa: F401  (no longer needed by the paper cubes' checks)

    out['scipy_spatial_s'] = time.perf_counter() - t
    t = time.perf_counter()
    import yourdfpy  # noqa: F401  (imports trimesh)

    out['yourdfpy_trimesh_import_s'] = time.perf_counter() - t
    t = time.perf_counter()
    Hand.from_urdf(PAPER_HAND_URDF)
    out['urdf_parse_s'] = time.perf_counter() - t
    g = o.grid(576)
    _, members, lab = o.finite_class_members(g.quaternions, o.cube_group())
    t = time.perf_counter()
    o.sphere_hull_graph(o.np.concatenate([members, -members]), o.np.concatenate([lab, lab]))
    out['hull_576_cube_s'] = time.perf_counter() - t
    return out


def baseline_commands(rev: str, folder: Path) -> dict[str, list[str]]:
    """
    Return the two checks' commands: at git revision ``rev`` and in this tree.

    Return the two checks as the code of git revision ``rev`` runs them (extracted into
    ``folder``, run from there with this venv), and as this tree runs them, both through
    ``python -m cage_ros.tools.cli`` so that the two differ only in the code.
    """
    import io
    import tarfile

    data = subprocess.run(['git', '-C', str(ROOT), 'archive', rev, 'cage_ros'], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(folder, filter='data')
    out = {}
    for name, path in SCENES.items():
        args = ['-c', 'import sys; from cage_ros.tools.cli import main; sys.exit(main())', 'check',
                str(path),
                '--quiet']
        out[f'{name} at {rev}'] = ['env', f'PYTHONPATH={folder}', PY] + args
        out[f'{name} this tree'] = [PY] + args
    return out


def measure(repeats: int = 7, baseline: str | None = None) -> dict:
    cmds = commands()
    if baseline:
        import tempfile

        tmp = tempfile.mkdtemp(prefix='cage_cold_')
        cmds.update(baseline_commands(baseline, Path(tmp)))
    times: dict[str, list[float]] = {k: [] for k in cmds}
    for name, cmd in cmds.items():  # one untimed run each: page cache, pyc files
        wall(cmd)
    for _ in range(repeats):
        for name, cmd in cmds.items():
            times[name].append(wall(cmd))
    print(f'\nCold start (fresh processes, median of {repeats}; {os.cpu_count()} CPUs, '
          f'load average {os.getloadavg()[0]:.1f}, '
          f"workers={os.environ.get('CAGE_ROS_WORKERS', 'default')})")
    floor = statistics.median(times['python -c pass'])
    rows = []
    for name, ts in times.items():
        med = statistics.median(ts)
        target = (f"≤ {TARGET_S} s: {'met' if med <= TARGET_S else 'missed'}"
                  if name.startswith('cage-ros') else '')
        rows.append((name, med, min(ts), max(ts), med - floor, target))
    w = max(len(r[0]) for r in rows)
    print(f"{'command'.ljust(w)}  median s  min s   max s   minus floor s  target")
    for name, med, lo, hi, extra, target in rows:
        print(f'{name.ljust(w)}  {med:8.3f}  {lo:6.3f}  {hi:6.3f}  {extra:13.3f}  {target}')

    breakdown = {}
    for name, path in SCENES.items():
        proc = subprocess.run([PY, str(Path(__file__).resolve()), '--phases', str(path)],
                              capture_output=True, text=True, timeout=600, env=_env())
        if proc.returncode != 0:
            print(f'phases of {name}: failed: {proc.stderr.strip()[-300:]}')
            continue
        breakdown[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    if breakdown:
        print("\nWhere a fresh check's time goes (one process per scene, s)")
        keys = [('numpy_s', 'import numpy'),
                ('engine_imports_s', 'import cage_ros.engine.query, scene'),
                ('scene_and_hand_s', 'load scene + paper hand (prebuilt)'),
                ('check_s', 'check_cage (compute_time)'),
                ('scipy_spatial_s', 'avoided: import scipy.spatial'),
                ('yourdfpy_trimesh_import_s', 'avoided: import yourdfpy + trimesh'),
                ('urdf_parse_s', "avoided: parse the paper hand's URDF"),
                ('hull_576_cube_s', 'avoided: build the 576 cube-reduced hull')]
        names = list(breakdown)
        w = max(len(label) for _, label in keys)
        print(f"{'phase'.ljust(w)}  " + '  '.join(n.rjust(8) for n in names))
        for key, label in keys:
            cells = []
            for n in names:
                b = breakdown[n]
                cell = f'{b[key]:.3f}'
                if key == 'check_s':
                    cell = f"{b[key]:.3f} ({b['compute_time_s']:.3f})"
                cells.append(cell.rjust(8))
            print(f'{label.ljust(w)}  ' + '  '.join(cells))
        for n in names:
            b = breakdown[n]
            print(f"{n}: {b['verdict']}; heavy modules loaded by the check: "
                  f"{', '.join(b['loaded']) or 'none'}")
    return {'median_s': {k: statistics.median(v) for k, v in times.items()}, 'phases': breakdown}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--baseline', metavar='REV',
                    help='also time the checks with the code of this git '
                    'revision (e.g. the commit before the cold-start work), in the same run')
    ap.add_argument('--phases', metavar='SCENE', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.phases:
        print(json.dumps(phases(args.phases)))
        return 0
    measure(args.repeats, args.baseline)
    return 0


if __name__ == '__main__':
    sys.exit(main())
