"""
Batch screening figures (issue 13): rows/s, cluster scaling, worker memory, driver memory.

    .venv/bin/python bench/batch.py            # everything (about 10 minutes here)
    .venv/bin/python bench/batch.py --rows 100 --big-rows 20000   # shorter

1. local, 2 cores: ``cage-ros batch`` on the engine's worker pool, paper hand, 0.020 m cube,
   1 mm voxels, 4608 orientations, certified, half caged / half escaping postures (the
   paper's posture scaled by 0.95–1.1, resp. 0.2–0.75, each joint jittered by ±0.01 rad).
   "warm": after a warm-up batch of other rows (workers started, hand, grids and hulls
   loaded); "cold" includes all of that.
2. a local Dask cluster (loopback) with 2 workers vs 1 worker on the same rows (warm).
3. memory per worker: the peak RSS (VmHWM) of the pool's and the cluster's workers.
4. the driver's peak RSS on a 10^5-row Parquet input (cheap rows: the object outside the
   position box, answered UNKNOWN at once, so the figure is the driver's streaming, not
   the engine).

Each part runs in its own process so that its peak memory is its own.  Compare ratios
within one run: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PY = sys.executable
JOINTS = [f'finger{f}_joint{j}' for f in range(8) for j in range(1, 5)]
PAPER = [0.8727 if j == 1 else 0.6981 for f in range(8) for j in range(1, 5)]  # 50/40/40/40 deg


def posture(i: int, rng) -> list[float]:
    """Even rows caged (the paper's posture x 0.95..1.1), odd rows escaping (x 0.2..0.75)."""
    s = rng.uniform(0.95, 1.1) if i % 2 == 0 else rng.uniform(0.2, 0.75)
    return [s * q + rng.uniform(-0.01, 0.01) for q in PAPER]


def write_scene(folder: Path, voxel: float = 0.001, orientations: int = 4608) -> Path:
    path = folder / f'scene_{voxel}_{orientations}.yaml'
    path.write_text('hand: paper\nobject: {type: box, dimensions: [0.020, 0.020, 0.020]}\n'
                    'pose: {position: [0.0, 0.0, 0.015]}\n'
                    f'grid: {{voxel_size: {voxel}, box_size: 0.1, orientations: {orientations}}}\n'
                    'mode: certified\n')
    return path


def write_queries(path: Path, n: int, seed: int = 0, z: float = 0.015) -> Path:
    """Return a Parquet query table of ``n`` paper-cube postures (streamed out in row groups)."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(seed)
    names = ['id', *JOINTS, 'x', 'y', 'z', 'qx', 'qy', 'qz', 'qw']
    with pq.ParquetWriter(
        path, pa.schema([('id', pa.string())] + [(c, pa.float64()) for c in names[1:]])
    ) as w:
        for start in range(0, n, 5000):
            rows = [posture(i, rng) for i in range(start, min(n, start + 5000))]
            cols = {'id': [f'g{seed}_{i}' for i in range(start, start + len(rows))]}
            for k, j in enumerate(JOINTS):
                cols[j] = [r[k] for r in rows]
            for c, v in zip(('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw'),
                            (0.0, 0.0, z, 0.0, 0.0, 0.0, 1.0)):
                cols[c] = [v] * len(rows)
            w.write_table(pa.table(cols, schema=w.schema))
    return path


def paper_rows(n: int, voxel: float = 0.002, orientations: int = 576, seed: int = 0):
    """``(BatchJob, [BatchRow])`` of ``n`` paper-cube postures (for bench/cluster_engines.py)."""
    from cage_ros.tools.batch import load_job

    folder = Path(tempfile.mkdtemp(prefix='cage_batch_'))
    job, rows = load_job(write_queries(folder / 'q.parquet', n, seed),
                         write_scene(folder, voxel, orientations),
                         2.0, None, None)
    return job, list(rows)


def _cpu_seconds(pids) -> float:
    """User + system CPU seconds of processes (Linux /proc)."""
    total = 0.0
    tick = os.sysconf('SC_CLK_TCK')
    for pid in pids:
        try:
            with open(f'/proc/{pid}/stat') as fh:
                fields = fh.read().rsplit(')', 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            continue
    return total


def _pool_pids() -> list[int]:
    from cage_ros.engine import parallel

    pool = parallel._pool
    return [p.pid for p in getattr(pool, '_processes', {}).values()] if pool is not None else []


def _rss_self() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# ----------------------------------------------------------------- the parts (own processes)

def _tables(rows: int, workers: int) -> tuple[Path, Path, Path, Path]:
    """
    Return a folder, the 1 mm / 4608 scene, a warm-up table and the main table.

    The warm-up table has 4 rows a worker.
    """
    folder = Path(tempfile.mkdtemp(prefix='cage_batch_'))
    return (folder, write_scene(folder),
            write_queries(folder / 'warm.parquet', 4 * workers, seed=1),
            write_queries(folder / 'main.parquet', rows, seed=2))


def part_local(rows: int, workers: int) -> dict:
    from cage_ros.engine import parallel
    from cage_ros.tools.batch import run_batch

    folder, scene, warm, main = _tables(rows, workers)
    t = time.perf_counter()
    run_batch(warm, folder / 'warm.out.parquet', scene=scene, workers=workers, progress=False)
    cold_s = time.perf_counter() - t
    cpu0 = _cpu_seconds(_pool_pids())
    s = run_batch(main, folder / 'main.out.parquet', scene=scene, workers=workers, progress=False)
    cpu = _cpu_seconds(_pool_pids()) - cpu0
    return {
        'rows': s.checked,
        'seconds': s.seconds,
        'rows_per_s': s.rate,
        'counts': s.counts,
        'cpu_s': cpu,
        'load': os.getloadavg()[0],
        'warmup_s': cold_s,
        'cold_rows_per_s': (s.checked + 4 * workers) / (cold_s + s.seconds),
        'worker_rss': parallel.worker_peak_rss(),
        'driver_rss': _rss_self(),
    }


def part_cluster(rows: int, workers: int) -> dict:
    from cage_ros.tools.batch import run_batch
    from distributed import Client, LocalCluster

    folder, scene, warm, main = _tables(rows, workers)
    t = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None, worker_dashboard_address=None) as cluster, \
            Client(cluster) as client:
        startup = time.perf_counter() - t
        run_batch(warm, folder / 'warm.out.parquet', scene=scene,
                  cluster=cluster.scheduler_address,
                  progress=False)
        cpu0 = sum(client.run(time.process_time).values())
        s = run_batch(main, folder / 'main.out.parquet', scene=scene,
                      cluster=cluster.scheduler_address,
                      progress=False)
        cpu = sum(client.run(time.process_time).values()) - cpu0

        def hwm():
            with open('/proc/self/status') as fh:
                return next(
                    int(line.split()[1]) * 1024 for line in fh if line.startswith('VmHWM:')
                )

        rss = max(client.run(hwm).values())
    return {
        'rows': s.checked,
        'seconds': s.seconds,
        'rows_per_s': s.rate,
        'counts': s.counts,
        'workers': workers,
        'startup_s': startup,
        'worker_rss': rss,
        'cpu_s': cpu,
        'load': os.getloadavg()[0],
    }


def part_driver_rss(rows: int) -> dict:
    from cage_ros.tools.batch import read_table, run_batch

    folder = Path(tempfile.mkdtemp(prefix='cage_batch_'))
    scene = write_scene(folder)
    queries = write_queries(folder / 'big.parquet', rows, seed=3, z=1.0)  # outside the 0.1 m box
    base = _rss_self()
    s = run_batch(queries, folder / 'big.out.parquet', scene=scene, progress=False, chunk_size=64)
    table = read_table(folder / 'big.out.parquet')
    return {
        'rows': s.checked,
        'seconds': s.seconds,
        'rows_per_s': s.rate,
        'out_rows': table.num_rows,
        'out_unique_ids': len(set(table.column('id').to_pylist())),
        'driver_rss': _rss_self(),
        'rss_before_batch': base,
        'input_bytes': queries.stat().st_size,
    }


def _run_part(name: str, **kwargs) -> dict:
    args = [PY, str(Path(__file__).resolve()), '--part',
            name] + [f"--{k.replace('_', '-')}={v}" for k, v in kwargs.items()]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=7200)
    if proc.returncode != 0:
        return {'error': (proc.stderr.strip().splitlines() or ['failed'])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def mib(x) -> str:
    return f'{x / 2**20:.0f}' if isinstance(x, (int, float)) else '-'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--rows', type=int, default=200,
                    help='rows of the throughput runs (default 200)')
    ap.add_argument('--big-rows', type=int, default=100_000,
                    help='rows of the driver-memory run (default 10^5)')
    ap.add_argument('--part', choices=('local', 'cluster', 'driver'), help=argparse.SUPPRESS)
    ap.add_argument('--workers', type=int, default=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.part == 'local':
        print(json.dumps(part_local(a.rows, a.workers)))
        return 0
    if a.part == 'cluster':
        print(json.dumps(part_cluster(a.rows, a.workers)))
        return 0
    if a.part == 'driver':
        print(json.dumps(part_driver_rss(a.big_rows)))
        return 0

    print(f'\nBatch screening (cage-ros batch), {os.cpu_count()} CPUs: paper hand, 0.020 m cube, '
          '1 mm voxels, '
          f'4608 orientations, certified, {a.rows} rows half caged / half escaping')
    loc = _run_part('local', rows=a.rows, workers=2)
    if 'error' in loc:
        print(f"  local: error: {loc['error']}")
    else:
        print(f"  local, 2 worker processes: {loc['rows_per_s']:.1f} rows/s warm (target >= 20), "
              f"{loc['cold_rows_per_s']:.1f} rows/s including start-up ({loc['warmup_s']:.1f} s "
              'warm-up); '
              f"{loc['counts']}; worker peak RSS {mib(loc['worker_rss'])} MiB (target <= 400), "
              f"driver {mib(loc['driver_rss'])} MiB")
        print(f"    the workers used {loc['cpu_s']:.1f} CPU s for {loc['rows']} rows: "
              f"{loc['rows'] / max(loc['cpu_s'], 1e-9) * 2:.1f} rows/s on 2 otherwise idle cores "
              f"(load average {loc['load']:.1f} during this run)")
    c1 = _run_part('cluster', rows=a.rows, workers=1)
    c2 = _run_part('cluster', rows=a.rows, workers=2)
    for c in (c1, c2):
        if 'error' in c:
            print(f"  Dask local cluster: error: {c['error']}")
        else:
            print(f"  Dask local cluster, {c['workers']} worker(s): {c['rows_per_s']:.1f} rows/s "
                  'warm, '
                  f"start-up {c['startup_s']:.1f} s, worker peak RSS {mib(c['worker_rss'])} MiB; "
                  f"{c['counts']}; "
                  f"{c['cpu_s']:.1f} worker CPU s (load average {c['load']:.1f})")
    if 'error' not in c1 and 'error' not in c2:
        print(f"  Dask 2 workers / 1 worker: {c2['rows_per_s'] / c1['rows_per_s']:.2f}x (target "
              '>= 1.7x)')
    d = _run_part('driver', big_rows=a.big_rows)
    if 'error' in d:
        print(f"  driver RSS: error: {d['error']}")
    else:
        print(f"  driver on a {d['rows']}-row Parquet input ({d['input_bytes'] / 2**20:.1f} MiB): "
              'peak RSS '
              f"{mib(d['driver_rss'])} MiB (target < 500; {mib(d['rss_before_batch'])} MiB before "
              'the batch), '
              f"{d['rows_per_s']:.0f} rows/s, output {d['out_rows']} rows, {d['out_unique_ids']} "
              'distinct ids')
    sys.stdout.flush()
    return 0


if __name__ == '__main__':
    sys.exit(main())
