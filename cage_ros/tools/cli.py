"""
The ``cage-ros`` command line.

Subcommands:

* ``cage-ros check SCENE.yaml [--json] [--mode M] [--orientations N]`` — answer one query;
* ``cage-ros render SCENE.yaml -o OUT.png [--slice z=Z]`` — a picture of the query;
* ``cage-ros demo`` — the paper's two cubes, then (with ROS) the live node demo;
* ``cage-ros call``, ``replay``, ``pose``, ``verdict`` — ROS tools (a service call, a bag,
  a posture on joint_states, the latest verdict);
* ``cage-ros batch QUERIES --scene SCENE.yaml [-o OUT] [--cluster ADDRESS]`` — a table of
  queries (see :mod:`cage_ros.tools.batch`).

Exit status: 0 for any verdict, 2 for a bad scene or query (a one-line message says what and
why), 1 for an internal error, 130 when interrupted; never a traceback.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

from .common import Progress, run_scene

EXAMPLES = Path(__file__).resolve().parents[1] / 'data' / 'examples'


def format_result(result, scene=None) -> str:
    """Return a short human summary of a :class:`cage_ros.engine.result.CageResult`."""
    cert = 'certified' if result.certified else 'not certified'
    lines = [f'verdict: {result.verdict.name} ({cert}, {result.mode} mode)']
    if scene is not None:
        lines.append(f'object: {scene.obj.source} at '
                     f'{[round(float(v), 6) for v in scene.position]} m')
    lines.append(f'free components: {result.free_components}')
    if result.caged_volume:
        lines.append(f'caged volume: {result.caged_volume:.3e} m^3')
    lines.append(f'orientations: {result.orientation_samples} samples, '
                 f'{result.orientations_evaluated} '
                 f'evaluated (covering radius {result.covering_radius * 57.29577951308232:.2f} '
                 'deg)')
    lines.append(f'voxels: {result.voxel_size:g} m in a {result.box_size:g} m box')
    if result.escape_path:
        lines.append(f'escape path: {len(result.escape_path)} poses')
    lines.append(f'time: {result.compute_time:.3f} s')
    if result.detail:
        lines.append(f'detail: {result.detail}')
    return '\n'.join(lines)


def cmd_check(args) -> int:
    from ..model.description import options_from_args

    progress = Progress(f'checking {Path(args.scene).name}',
                        enabled=None if not args.quiet else False)
    try:
        scene, result = run_scene(args.scene, args.mode, args.orientations, progress,
                                  options_from_args(args))
    finally:
        progress.close()
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(format_result(result, scene))
    return 0


def cmd_demo(args) -> int:
    print("cage_ros demo: the paper's eight-fingered hand (joints 50/40/40/40 deg)\n")
    for name in ('paper_cube_20mm.yaml', 'paper_cube_15mm.yaml'):
        path = EXAMPLES / name
        print(f'== {name}')
        progress = Progress('  evaluating orientations')
        try:
            scene, result = run_scene(path, progress=progress)
        finally:
            progress.close()
        print(format_result(result, scene))
        print()
    # --- live node demo (issue 4, cage_ros/ros/live_demo.py): runs when ROS 2 is present ---
    from ..ros.live_demo import live_demo_available, run_live_demo

    available, why = live_demo_available()
    if not available:
        print(f'(live node demo skipped: {why})')
        return 0
    return run_live_demo()
    # --- end live node demo ---


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='cage-ros', description=(
        'Decide whether a robot hand cages an object (discretised 6-D configuration space).'))
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('check', help='answer the caging query in a scene file')
    p.add_argument('scene', help='scene YAML file (see README: scene file schema)')
    p.add_argument('--json', action='store_true',
                   help='print one JSON object instead of a summary')
    p.add_argument('--mode', choices=('nominal', 'certified'), help="override the scene's mode")
    p.add_argument('--orientations', type=int,
                   help='override grid.orientations (72, 576, 4608, 36864)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    from ..model.description import add_arguments

    add_arguments(p)  # --package NAME=DIR, --xacro-arg NAME:=VALUE
    p.set_defaults(func=cmd_check)
    p = sub.add_parser('demo',
                       help="run the paper's two cubes (and the live node demo when ROS is "
                            'present)')
    p.set_defaults(func=cmd_demo)
    # --- ROS subcommands (issue 4): `call` (cage_ros/ros/call_cli.py),
    # `replay` (cage_ros/ros/replay.py) ---
    from ..ros import call_cli, replay

    call_cli.add_parser(sub)
    replay.add_parser(sub)
    # --- end ROS subcommands ---
    # --- first steps with the node (issue 15): `pose`, `verdict` (cage_ros/ros/topic_cli.py) ---
    from ..ros import topic_cli

    topic_cli.add_parsers(sub)
    # --- end first steps ---
    # --- pictures (issue 8): `render` (cage_ros/tools/render.py) ---
    from . import render

    render.add_parser(sub)
    # --- end pictures ---
    # --- batch screening (issue 13): `batch` (cage_ros/tools/batch.py) ---
    from . import batch

    batch.add_parser(sub)
    # --- end batch screening ---
    return parser


def one_line(text, limit: int = 1000) -> str:
    """
    Return an error message on one line (library messages may span several).

    At most ``limit`` characters.
    """
    line = ' '.join(str(text).split())
    return line if len(line) <= limit else line[:limit - 3] + '...'


def main(argv: list[str] | None = None) -> int:
    """
    Run ``cage-ros``; returns the exit status.

    Every failure is one line on stderr, never a traceback: 2 for bad input (a scene, URDF,
    mesh, bag or query that is refused, with the reason), 1 for an internal error (set
    ``CAGE_ROS_DEBUG=1`` to see its traceback), 130 when interrupted.
    """
    import os

    from ..engine.errors import CageError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CageError as exc:
        print(f'cage-ros {args.command}: error: {one_line(exc)}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `cage-ros check … --json | head -1`
        try:
            sys.stdout = open(os.devnull, 'w')  # noqa: SIM115 - no flush error at exit
        except OSError:
            pass
        return 1
    except MemoryError:
        print(f'cage-ros {args.command}: error: out of memory', file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - one line, not a traceback, for a user
        if os.environ.get('CAGE_ROS_DEBUG'):
            raise
        print(f'cage-ros {args.command}: internal error: {type(exc).__name__}: {one_line(exc)} '
              '(set CAGE_ROS_DEBUG=1 to see the traceback)', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
