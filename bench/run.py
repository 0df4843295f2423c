"""
cage_ros benchmark: prints the figures of issue 6 (and issue 12's cold start) as tables.

    make bench                     # everything (the baseline takes several minutes)
    .venv/bin/python bench/run.py --quick      # skip the baseline and 36864
    .venv/bin/python bench/run.py --no-general # skip the general-shape family vs OMPL (long)
    make bench BENCH_ARGS=--general-quick      # that family on a quick subset only

Each case runs in a fresh worker process (``bench/case.py``) so that its peak resident
memory is its own.  "cold" is the first query of that process (it loads the orientation
grids and starts the worker pool); "warm" is the same query again with the evaluation
cache cleared (what a running node pays for a new posture).  Times are wall-clock on this
machine, so compare ratios measured in the same run, not absolute figures across runs.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys

HERE = Path(__file__).resolve().parent
PY = sys.executable


def run_case(**kwargs) -> dict:
    args = [PY, str(HERE / 'case.py')]
    for k, v in kwargs.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=7200)
    if proc.returncode != 0:
        return {'error': proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else 'failed'}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def mib(x) -> str:
    return f'{x / 2**20:.0f}' if isinstance(x, (int, float)) else '-'


def table(title: str, header: list[str], rows: list[list]) -> None:
    print(f'\n{title}')
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print('  '.join(str(h).ljust(w) for h, w in zip(header, widths)))
    print('  '.join('-' * w for w in widths))
    for r in rows:
        print('  '.join(str(c).ljust(w) for c, w in zip(r, widths)))
    sys.stdout.flush()


def fmt(t) -> str:
    return f'{t:.3f}' if isinstance(t, (int, float)) else '-'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--quick', action='store_true', help='skip the baseline and the 36864 grid')
    ap.add_argument('--no-node', action='store_true', help='skip the node latency measurement')
    ap.add_argument('--no-cold', action='store_true',
                    help='skip the fresh-process (cold start) timing')
    ap.add_argument('--no-batch', action='store_true',
                    help='skip the batch screening figures (bench/batch.py)')
    ap.add_argument('--no-general', action='store_true',
                    help='skip the general-shape family against the OMPL peer '
                         '(bench/ompl_peer.py; '
                         'the whole family takes 20-40 min)')
    ap.add_argument('--general-quick', action='store_true',
                    help='the general-shape family on its quick subset (bench/ompl_peer.py '
                         '--quick)')
    args = ap.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    print(f'cage_ros benchmark — {os.cpu_count()} CPUs, '
          f"workers={os.environ.get('CAGE_ROS_WORKERS', 'default')}")
    sizes = [576, 4608] + ([] if args.quick else [36864])
    rows = []
    ours_576 = {}
    for cube in (0.020, 0.015):
        for n in sizes:
            r = run_case(cube=cube, orientations=n, mode='certified', voxel=0.001)
            if 'error' in r:
                rows.append([f'{cube * 1000:.0f} mm', n, 'error: ' + r['error'], '', '', '', '',
                             ''])
                continue
            rows.append([f'{cube * 1000:.0f} mm', n,
                         r['verdict'] + (' (certified)' if r['certified'] else ''),
                         fmt(r['warm_s']), fmt(r['cold_s']), mib(r['rss_main']),
                         mib(r['rss_workers']),
                         r['evaluated']])
            if n == 576:
                ours_576[cube] = r['warm_s']
    table('Paper hand, certified mode, 0.001 m voxels (time to the final verdict)',
          ['cube', 'orientations', 'verdict', 'warm s', 'cold s', 'RSS MiB', 'worker RSS MiB',
           'orientations evaluated'], rows)

    if not args.quick:
        rows = []
        for cube in (0.020, 0.015):
            b = run_case(cube=cube, orientations=576, mode='baseline', voxel=0.001)
            ratio = (
                (b['warm_s'] / ours_576[cube]) if 'warm_s' in b and ours_576.get(cube) else None
            )
            rows.append([f'{cube * 1000:.0f} mm', b.get('verdict', b.get('error')),
                         fmt(b.get('warm_s')),
                         mib(b.get('rss_main')), fmt(ours_576.get(cube)),
                         f'{ratio:.0f}x' if ratio else '-'])
        table('Baseline (bench/baseline.py: the paper done plainly) vs ours, 576 orientations',
              ['cube', 'baseline verdict', 'baseline s', 'baseline RSS MiB', 'ours s',
               'baseline/ours'], rows)

    rows = []
    for voxel in (0.002, 0.001, 0.0005):
        r = run_case(cube=0.020, orientations=576, mode='nominal', voxel=voxel)
        rows.append([voxel, r.get('voxels', '-'), r.get('verdict', r.get('error')),
                     fmt(r.get('warm_s')),
                     mib(r.get('rss_main'))])
    table('Scaling with voxels (0.020 m cube, 576 orientations, nominal: every orientation '
          'evaluated)',
          ['voxel m', 'voxels in region', 'verdict', 'warm s', 'RSS MiB'], rows)
    rows = []
    for n in [72, 576, 4608] + ([] if args.quick else [36864]):
        r = run_case(cube=0.015, orientations=n, mode='nominal', voxel=0.001)
        rows.append([n, r.get('evaluated', '-'), r.get('verdict', r.get('error')),
                     fmt(r.get('warm_s')),
                     mib(r.get('rss_main'))])
    table('Scaling with orientations (0.015 m cube, 0.001 m, nominal)',
          ['orientations', 'evaluated', 'verdict', 'warm s', 'RSS MiB'], rows)

    # near-threshold cubes (bench/proofs.py), in its own process
    proc = subprocess.run([PY, str(HERE / 'proofs.py')], capture_output=True, text=True,
                          timeout=3600)
    print('\n' + (proc.stdout.strip() if proc.returncode == 0 else
                  'proofs.py failed: ' + (proc.stderr.strip().splitlines() or ['?'])[-1]))
    sys.stdout.flush()

    if not args.no_cold:
        from cold_start import measure as measure_cold_start

        measure_cold_start(repeats=5)

    if not args.no_batch:
        # bench/batch.py (issue 13): rows/s local and on a Dask cluster, worker and driver memory
        extra = ['--rows', '100', '--big-rows', '20000'] if args.quick else []
        sys.stdout.flush()
        subprocess.run([PY, str(HERE / 'batch.py'), *extra], timeout=7200)

    if not args.no_general:
        cmd = [PY, str(HERE / 'ompl_peer.py')] + (
            ['--quick'] if args.general_quick or args.quick else []
        )
        print(f"\n$ {' '.join(cmd[1:])}", flush=True)
        rc = subprocess.run(cmd).returncode
        if rc != 0:
            print(f'general family: bench/ompl_peer.py failed (exit status {rc})')

    if not args.no_node:
        try:
            from node_latency import measure
        except ImportError as exc:  # the node benchmark needs the ROS environment
            print(f'\nnode latency: skipped ({exc})')
        else:
            measure()
    return 0


if __name__ == '__main__':
    sys.exit(main())
