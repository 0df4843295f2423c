"""
Dask distributed vs Ray for ``cage-ros batch --cluster``: the measurement behind the choice.

    .venv/bin/python bench/cluster_engines.py            # Dask (installed), Ray if importable
    PYTHONPATH=/path/to/ray/site-packages .venv/bin/python bench/cluster_engines.py

For each engine that imports: a local cluster of 2 worker processes (1 thread each, on
127.0.0.1), and

* start-up: seconds from nothing to a cluster that has answered one task on each worker;
* memory: resident memory (RSS) of every process the cluster started (scheduler / GCS,
  raylet, nannies, workers …), idle and after the rows below, and per worker;
* overhead: round trips of 200 empty tasks (tasks/s);
* throughput: the same 48 rows of the paper hand (0.020 m cube, 2 mm voxels, 576
  orientations, certified) through :func:`cage_ros.tools.batch.check_rows` in chunks of 4, rows/s
  (the first chunk on each worker pays for building the hand and the grids).

Ray is not a dependency of cage_ros: install it in a separate folder to measure it
(``pip install --target DIR ray``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import sys
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _rss_tree() -> tuple[int, list[tuple[str, int]]]:
    import psutil

    me = psutil.Process()
    procs = []
    for p in me.children(recursive=True):
        try:
            procs.append((' '.join(p.cmdline()[:3])[-60:], p.memory_info().rss))
        except psutil.Error:
            continue
    return sum(r for _, r in procs), procs


def _noop(x=None):
    return os.getpid()


def _rows(n: int = 48):
    from batch import paper_rows  # bench/batch.py

    return paper_rows(n, voxel=0.002, orientations=576)


def measure_dask() -> dict:
    from cage_ros.tools.batch import check_rows_in_worker as check_rows
    from distributed import Client, LocalCluster

    t = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                           dashboard_address=None, worker_dashboard_address=None)
    client = Client(cluster)
    client.run(_noop)
    startup = time.perf_counter() - t
    idle, procs = _rss_tree()
    worker_pids = set(client.run(os.getpid).values())
    t = time.perf_counter()
    client.gather([client.submit(_noop, i, pure=False) for i in range(200)])
    tasks = 200 / (time.perf_counter() - t)
    job, rows = _rows()
    chunks = [rows[i:i + 4] for i in range(0, len(rows), 4)]
    t = time.perf_counter()
    out = client.gather([client.submit(check_rows, job, c, pure=False) for c in chunks])
    rate = len(rows) / (time.perf_counter() - t)
    busy, _ = _rss_tree()
    import psutil

    per_worker = max(psutil.Process(p).memory_info().rss for p in worker_pids)
    client.close()
    cluster.close()
    return {
        'engine': 'dask',
        'startup_s': startup,
        'rss_idle': idle,
        'rss_after': busy,
        'worker_rss': per_worker,
        'processes': len(procs),
        'tasks_per_s': tasks,
        'rows_per_s': rate,
        'verdicts': sorted({r.verdict for c in out for r in c}),
    }


def measure_ray() -> dict:
    from cage_ros.tools.batch import check_rows_in_worker as check_rows
    import ray

    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address='127.0.0.1',
             log_to_driver=False, configure_logging=False)
    noop = ray.remote(num_cpus=1)(_noop)
    pids = set(ray.get([noop.remote(i) for i in range(8)]))
    startup = time.perf_counter() - t
    idle, procs = _rss_tree()
    t = time.perf_counter()
    ray.get([noop.remote(i) for i in range(200)])
    tasks = 200 / (time.perf_counter() - t)
    job, rows = _rows()
    chunks = [rows[i:i + 4] for i in range(0, len(rows), 4)]
    remote_rows = ray.remote(num_cpus=1)(check_rows)
    t = time.perf_counter()
    out = ray.get([remote_rows.remote(job, c) for c in chunks])
    rate = len(rows) / (time.perf_counter() - t)
    busy, procs2 = _rss_tree()
    import psutil

    per_worker = 0
    for p in psutil.Process().children(recursive=True):
        try:
            if 'ray::' in ' '.join(p.cmdline()) or 'default_worker' in ' '.join(p.cmdline()):
                per_worker = max(per_worker, p.memory_info().rss)
        except psutil.Error:
            pass
    ray.shutdown()
    return {
        'engine': 'ray',
        'startup_s': startup,
        'rss_idle': idle,
        'rss_after': busy,
        'worker_rss': per_worker,
        'processes': len(procs2),
        'tasks_per_s': tasks,
        'rows_per_s': rate,
        'worker_pids': len(pids),
        'verdicts': sorted({r.verdict for c in out for r in c}),
    }


def main() -> int:
    results = []
    for name, fn in (('dask', measure_dask), ('ray', measure_ray)):
        try:
            __import__({'dask': 'distributed', 'ray': 'ray'}[name])
        except ImportError as exc:
            print(f'{name}: not importable ({exc})')
            continue
        r = fn()
        results.append(r)
        print(json.dumps(r))
    print(f"\n{'engine':6}  {'start-up s':>10}  {'RSS idle MiB':>12}  {'RSS after MiB':>13}  "
          f"{'worker MiB':>10}  {'processes':>9}  {'empty tasks/s':>13}  {'rows/s':>6}")
    for r in results:
        print(f"{r['engine']:6}  {r['startup_s']:10.1f}  {r['rss_idle'] / 2**20:12.0f}  "
              f"{r['rss_after'] / 2**20:13.0f}  {r['worker_rss'] / 2**20:10.0f}  "
              f"{r['processes']:9d}  "
              f"{r['tasks_per_s']:13.0f}  {r['rows_per_s']:6.1f}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
