"""
`cage-ros batch --cluster` on a real Dask cluster: 2 worker processes on 127.0.0.1.

200 rows (paper hand, postures from open to closed, four objects; 2 mm voxels, 576
orientations, certified): the cluster's table equals the serial run's row by row; then one
worker process is killed (SIGKILL) mid-run and the batch still completes with every row
present exactly once, and still equal to the serial run.
"""

from __future__ import annotations

import os
import signal

import pytest

pytest.importorskip('distributed')  # in requirements.lock: present in every `make setup`
from batch_rows import table_rows, write_jsonl  # noqa: E402, I100
from cage_ros.tools.batch import read_table, run_batch  # noqa: E402
from distributed import Client, LocalCluster  # noqa: E402


@pytest.fixture(scope='module')
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None, worker_dashboard_address=None) as c, \
            Client(c, set_as_default=False) as client:
        yield c, client


@pytest.fixture(scope='module')
def queries(tmp_path_factory):
    folder = tmp_path_factory.mktemp('cluster_batch')
    n = write_jsonl(folder / 'q.jsonl')
    assert n >= 200
    serial = run_batch(folder / 'q.jsonl', folder / 'serial.parquet', workers=1, time_budget=20.0,
                       progress=False)
    assert serial.checked == n and not serial.interrupted
    return folder, n, table_rows(read_table(folder / 'serial.parquet'))


def test_cluster_listens_on_loopback_only(cluster):
    c, client = cluster
    assert c.scheduler_address.startswith('tcp://127.0.0.1:')
    assert all(addr.startswith('tcp://127.0.0.1:') for addr in client.nthreads())
    assert len(client.nthreads()) == 2


def test_cluster_table_equals_serial(cluster, queries):
    c, _ = cluster
    folder, n, serial = queries
    s = run_batch(folder / 'q.jsonl', folder / 'cluster.parquet', cluster=c.scheduler_address,
                  time_budget=20.0, progress=False)
    assert s.checked == n and not s.interrupted
    rows = table_rows(read_table(folder / 'cluster.parquet'))
    assert rows == serial
    verdicts = {r[2] for r in rows}
    assert {'CAGED', 'ESCAPES'} <= verdicts  # closed and open postures both screened


def test_cluster_survives_a_killed_worker(cluster, queries):
    c, client = cluster
    folder, n, serial = queries
    killed = []

    def kill_one(done):
        if not killed and done >= 40:
            pid = next(iter(client.run(os.getpid).values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    s = run_batch(folder / 'q.jsonl', folder / 'killed.parquet', cluster=c.scheduler_address,
                  time_budget=20.0, progress=False, on_chunk=kill_one)
    assert killed, 'the batch ended before a worker could be killed'
    assert not s.interrupted and s.checked == n
    table = read_table(folder / 'killed.parquet')
    ids = table.column('id').to_pylist()
    assert len(ids) == n and len(set(ids)) == n  # every row exactly once
    assert table_rows(table) == serial
    assert killed[0] not in client.run(os.getpid).values()  # the nanny started a new process
