"""
The public Python API (cage_ros.api) and `cage-ros batch` on this machine (no cluster).

Paper hand at 2 mm voxels / 576 orientations (cheap), certified mode.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

import pytest

pa = pytest.importorskip('pyarrow')  # in requirements.lock: present in every `make setup`
from batch_rows import (  # noqa: E402, I100
    GRID, JOINTS, OBJECTS, posture, table_rows, write_jsonl, write_scene)
from cage_ros import CageChecker, CheckResult, Query  # noqa: E402
from cage_ros.engine.result import QueryError, Verdict  # noqa: E402
from cage_ros.tools.batch import BatchError, read_table, run_batch  # noqa: E402
from cage_ros.tools.cli import main as cli_main  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

CUBE = OBJECTS['box20'][0]


def test_import_cage_ros_is_cheap():
    code = ("import sys, cage_ros; heavy = [m for m in ('numpy', 'cage_ros.api', 'pyarrow') if m "
            'in sys.modules];'
            "print(heavy); from cage_ros import CageChecker; print('cage_ros.api' in sys.modules)")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ['[]', 'True']


@pytest.fixture(scope='module')
def checker():
    return CageChecker('paper', CUBE, grid=GRID, time_budget=20.0)


def test_check_closed_and_open(checker):
    closed = checker.check(posture(1.0), ([0.0, 0.0, 0.015], [0.0, 0.0, 0.0, 1.0]))
    assert isinstance(closed, CheckResult)
    assert closed.verdict == Verdict.CAGED and closed.certified and closed.free_components >= 2
    assert (
        closed.caged_volume > 0 and closed.escape_path == () and closed.escape_path_length == 0.0
    )
    assert closed.voxel_size == pytest.approx(0.002) and 0 < closed.orientation_samples <= 576
    opened = checker.check(posture(0.3), [0.0, 0.0, 0.015, 0.0, 0.0, 0.0, 1.0])
    assert opened.verdict == Verdict.ESCAPES and opened.certified and len(opened.escape_path) >= 2
    start, end = opened.escape_path[0][0], opened.escape_path[-1][0]
    assert opened.escape_path_length >= float(((end - start) ** 2).sum() ** 0.5) > 0.01


def test_check_refuses_bad_queries(checker):
    with pytest.raises(QueryError, match='unknown joint'):
        checker.check({'finger9_joint1': 0.1}, (0.0, 0.0, 0.015))
    with pytest.raises(QueryError, match='unit length'):
        checker.check({}, ([0.0, 0.0, 0.015], [0.0, 0.0, 0.0, 2.0]))
    with pytest.raises(QueryError, match='outside the position box'):
        checker.check({}, (0.0, 0.0, 5.0))
    with pytest.raises(QueryError):
        CageChecker('paper', {'type': 'box', 'dimensions': [0.02]})
    with pytest.raises(QueryError, match='orientations'):
        CageChecker('paper', CUBE, grid={'orientations': 100})
    with pytest.raises(QueryError, match='no built-in hand'):
        CageChecker('no_such_hand.urdf', CUBE)


def test_check_many_matches_check_and_reports_bad_queries(checker):
    scales = [0.0, 0.5, 1.0, 1.1, 0.2, 0.95]
    queries = [Query(posture(s), (0.0, 0.0, 0.015)) for s in scales]
    queries.insert(3, Query({'finger0_joint1': float('nan')}, (0.0, 0.0, 0.015)))
    many = list(CageChecker('paper', CUBE, grid=GRID, time_budget=20.0,
                            workers=2).check_many(iter(queries)))
    assert len(many) == len(queries)
    bad = many.pop(3)
    assert bad.error and bad.verdict == Verdict.UNKNOWN and 'finite' in bad.detail
    for s, r in zip(scales, many):
        one = checker.check(posture(s), (0.0, 0.0, 0.015))
        assert (r.verdict, r.certified, r.free_components, r.caged_volume, len(r.escape_path)) == \
            (one.verdict, one.certified, one.free_components, one.caged_volume,
             len(one.escape_path))
        assert r.verdict == (Verdict.CAGED if s >= 0.95 else Verdict.ESCAPES)
    with pytest.raises(QueryError):
        list(checker.check_many([({'finger0_joint1': float('nan')}, (0.0, 0.0, 0.015))],
                                errors='raise'))


def _write_csv(path: Path, rows: list[list], header: list[str]) -> None:
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def test_batch_csv_and_parquet_with_bad_rows(tmp_path):
    scene = write_scene(tmp_path)
    header = ['id', *JOINTS, 'x', 'y', 'z', 'qx', 'qy', 'qz', 'qw']
    good = [[f'q{i}', *posture(s).values(), 0.0, 0.0, 0.015, 0, 0, 0, 1] for i,
            s in enumerate((1.0, 0.4))]
    rows = [good[0],
            ['not-a-number', 'abc', *list(posture(1.0).values())[1:], 0.0, 0.0, 0.015, 0, 0, 0, 1],
            ['non-unit', *posture(1.0).values(), 0.0, 0.0, 0.015, 0, 0, 0, 3],
            ['outside', *posture(1.0).values(), 0.0, 0.0, 2.0, 0, 0, 0, 1],
            ['base-pose', *posture(0.4).values(), '', '', '', '', '', '', ''],
            good[1]]
    _write_csv(tmp_path / 'q.csv', rows, header)
    out = tmp_path / 'out.csv'
    s = run_batch(tmp_path / 'q.csv', out, scene=scene, workers=2, progress=False)
    assert s.checked == 6 and not s.interrupted
    t = read_table(out)
    got = {r['id']: r for r in t.to_pylist()}
    assert list(got) == ['q0', 'not-a-number', 'non-unit', 'outside', 'base-pose', 'q1']
    assert got['q0']['verdict'] == 'CAGED' and got['q0']['certified']
    assert got['q1']['verdict'] == got['base-pose']['verdict'] == 'ESCAPES'
    assert got['q1']['escape_path_length'] > 0 and got['q1']['escape_path_poses'] >= 2
    assert (
        got['not-a-number']['verdict'] == 'UNKNOWN'
        and 'finger0_joint1' in got['not-a-number']['detail']
    )
    assert 'unit quaternion' in got['non-unit']['detail']
    assert 'outside the position box' in got['outside']['detail']
    assert [r['row'] for r in t.to_pylist()] == list(range(6))

    # the same rows as Parquet (typed columns, nulls for the empty cells), output Parquet
    table = pa.table({c: [r[k] if r[k] != '' else None for r in rows[:1] + rows[4:]] for k,
                      c in enumerate(header)})
    table = table.set_column(0, 'id', table.column('id').cast(pa.string()))
    pq.write_table(
        table.cast(pa.schema([('id', pa.string())] + [(c, pa.float64()) for c in header[1:]])),
        tmp_path / 'q.parquet',
    )
    s = run_batch(tmp_path / 'q.parquet', tmp_path / 'out.parquet', scene=scene, workers=1,
                  progress=False)
    t2 = pq.read_table(tmp_path / 'out.parquet')
    assert t2.column('verdict').to_pylist() == ['CAGED', 'ESCAPES', 'ESCAPES']
    assert t2.schema.field('free_components').type == pa.int64()


def test_batch_refuses_bad_tables(tmp_path):
    scene = write_scene(tmp_path)
    _write_csv(tmp_path / 'typo.csv', [[0.1, 0.0]], ['finger0_joint1', 'fnger0_joint2'])
    with pytest.raises(BatchError, match='unknown column.*fnger0_joint2'):
        run_batch(tmp_path / 'typo.csv', tmp_path / 'o.parquet', scene=scene, progress=False)
    assert not (tmp_path / 'o.parquet').exists() and not (tmp_path / 'o.parquet.partial').exists()
    _write_csv(tmp_path / 'ok.csv', [[0.1]], ['finger0_joint1'])
    with pytest.raises(BatchError, match='needs --scene'):
        run_batch(tmp_path / 'ok.csv', tmp_path / 'o.parquet', progress=False)
    (tmp_path / 'exists.parquet').write_bytes(b'x')
    with pytest.raises(BatchError, match='exists: pass --resume'):
        run_batch(tmp_path / 'ok.csv', tmp_path / 'exists.parquet', scene=scene, progress=False)
    with pytest.raises(BatchError, match='cannot read the existing output'):
        run_batch(tmp_path / 'ok.csv', tmp_path / 'exists.parquet', scene=scene, resume=True,
                  progress=False)
    assert (tmp_path / 'exists.parquet').read_bytes() == b'x'  # a failed resume loses nothing
    assert cli_main(['batch', str(tmp_path / 'typo.csv'), '--scene', str(scene)]) == 2


def test_jsonl_interrupt_and_resume(tmp_path):
    """Ctrl-C mid-run leaves a readable table; --resume checks exactly the missing rows."""
    objects = {k: (obj, scales[::5]) for k, (obj, scales) in OBJECTS.items()}  # 40 rows
    n = write_jsonl(tmp_path / 'q.jsonl', objects)
    with open(tmp_path / 'q.jsonl', 'a') as fh:
        fh.write('{not json\n')
        fh.write(json.dumps({'id': 'bad-object', 'object': {'type': 'torus', 'dimensions': [1]},
                             'pose': {'position': [0, 0, 0.015]}}) + '\n')
    n += 2
    out = tmp_path / 'out.parquet'

    def stop(done):
        if done >= 12:
            raise KeyboardInterrupt

    first = run_batch(tmp_path / 'q.jsonl', out, workers=2, chunk_size=2, progress=False,
                      on_chunk=stop)
    assert first.interrupted and 12 <= first.checked < n
    part = pq.read_table(out)  # a complete, readable Parquet file
    assert part.num_rows == first.checked
    assert part.column('row').to_pylist() == list(range(first.checked))  # written in input order
    second = run_batch(tmp_path / 'q.jsonl', out, workers=2, chunk_size=2, resume=True,
                       progress=False)
    assert (
        not second.interrupted
        and second.kept == first.checked
        and second.checked == n - first.checked
    )
    full = pq.read_table(out)
    ids = full.column('id').to_pylist()
    assert len(ids) == len(set(ids)) == n
    assert sorted(full.column('row').to_pylist()) == list(range(n))
    verdicts = dict(zip(ids, full.column('verdict').to_pylist()))
    details = dict(zip(ids, full.column('detail').to_pylist()))
    assert verdicts['40'] == 'UNKNOWN' and 'not JSON' in details['40']
    assert verdicts['bad-object'] == 'UNKNOWN' and 'torus' in details['bad-object']
    assert verdicts['box20-0'] == 'ESCAPES' and verdicts['box20-9'] == 'CAGED'
    assert not (tmp_path / 'out.parquet.partial').exists()
    again = run_batch(tmp_path / 'q.jsonl', out, workers=1, resume=True, progress=False)
    assert again.checked == 0 and again.kept == n  # repeats nothing


def test_cli_sigint_leaves_readable_output(tmp_path):
    """`cage-ros batch` stopped by SIGINT (as Ctrl-C) exits 130 with a valid CSV."""
    objects = {'box20': (CUBE, [1.0, 0.3] * 40)}
    write_jsonl(tmp_path / 'q.jsonl', objects)
    out = tmp_path / 'out.csv'
    cmd = [sys.executable, '-m', 'cage_ros.tools.cli', 'batch', str(tmp_path / 'q.jsonl'), '-o',
           str(out),
           '--progress', '--chunk-size', '1']
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, 'CAGE_ROS_WORKERS': '2'}, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if any(
                line.startswith('checked ') and not line.startswith('checked 0/') for line in lines
            ):
                break
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)  # the whole group, as a terminal's Ctrl-C
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    stderr = ''.join(lines)
    assert proc.returncode in (0, 130), stderr
    t = read_table(out)
    assert 0 < t.num_rows <= 80 and t.column('row').to_pylist() == list(range(t.num_rows))
    assert 'rows/s' in stderr and 'Traceback' not in stderr
    if proc.returncode == 130:
        assert '--resume' in stderr


def test_local_pool_survives_a_killed_worker(tmp_path):
    """
    A worker process of the local pool killed mid-run.

    The pool restarts, the chunks not yet answered are sent again, and every row is in the table
    exactly once.
    """
    from cage_ros.engine import parallel

    objects = {k: (obj, scales[::4]) for k,
               (obj, scales) in OBJECTS.items() if k in ('box20', 'cylinder')}
    n = write_jsonl(tmp_path / 'q.jsonl', objects)
    serial = run_batch(tmp_path / 'q.jsonl', tmp_path / 'serial.parquet', workers=1,
                       time_budget=20.0,
                       progress=False)
    killed = []

    def kill_one(done):
        if not killed and done >= 6:
            pids = [p.pid for p in parallel._pool._processes.values()]
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    s = run_batch(tmp_path / 'q.jsonl', tmp_path / 'pool.parquet', workers=2, chunk_size=2,
                  time_budget=20.0,
                  progress=False, on_chunk=kill_one)
    assert killed and s.checked == serial.checked == n and not s.interrupted
    table = read_table(tmp_path / 'pool.parquet')
    assert len(set(table.column('id').to_pylist())) == table.num_rows == n
    assert table_rows(table) == table_rows(read_table(tmp_path / 'serial.parquet'))


def test_serial_batch_leaves_the_callers_process_alone(tmp_path):
    """
    `--workers 1` checks in the calling process.

    Ctrl-C must still work there, and the engine keeps its worker setting.
    """
    before = (signal.getsignal(signal.SIGINT), os.environ.get('CAGE_ROS_WORKERS'))
    write_jsonl(tmp_path / 'q.jsonl', {'box20': (CUBE, [0.3])})
    s = run_batch(tmp_path / 'q.jsonl', tmp_path / 'o.parquet', workers=1, progress=False)
    assert s.checked == 1
    assert (signal.getsignal(signal.SIGINT), os.environ.get('CAGE_ROS_WORKERS')) == before
