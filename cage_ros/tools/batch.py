"""
``cage-ros batch``: screen a table of queries against one base scene.

Input: a base scene (the scene YAML of ``cage-ros check``) and a query table:

* CSV or Parquet, one row per query: an optional ``id`` column, joint positions in columns
  named by joint (rad, m for prismatic joints), and the object's start pose in ``x y z``
  (m) and ``qx qy qz qw``.  Every column is optional; an empty cell (a null) takes the base
  scene's value.  A column that is neither ``id``, a pose column nor a joint of the hand is
  refused before anything runs (a misspelt joint must not silently keep its default).
* JSON Lines (``.jsonl``): one scene mapping per line (the scene file's keys, plus an
  optional ``id``); keys a line gives replace the base scene's (``--scene`` is optional:
  without it every line is a full scene).  Paths in a line are relative to the ``.jsonl``.

Output: one row per input row (:data:`SCHEMA`), Parquet by default or CSV, written in input
order while the run goes on into ``OUT.partial`` (row groups of :data:`ROWS_PER_GROUP`
rows), closed and renamed to ``OUT`` at the end, on Ctrl-C and on SIGTERM, so ``OUT`` is
always a complete, readable table.  ``--resume`` keeps the rows of an existing ``OUT``
(matched by ``id``: the input's, else the row number) and checks only the others.  A row
that cannot be checked gets verdict ``UNKNOWN`` and its error in ``detail``; the rest go on.

Where rows are checked: in this process (``--workers 1``), on the engine's worker pool
(:mod:`cage_ros.engine.parallel`, the default: each worker checks whole rows), or on a Dask
cluster (``--cluster tcp://scheduler:8786``).  The input is streamed in record batches and
at most a few chunks of rows are in flight, so memory does not grow with the table.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import signal
import sys
import threading
import time
from typing import Callable, Iterable, Iterator

from ..api import answer, CheckResult, chunked, map_in_pool, worker_setup
from ..engine.errors import CageError
from ..engine.result import DEFAULT_MEMORY_BUDGET

#: rows of input read at once (one Arrow record batch)
READ_BATCH = 1024
#: output rows per Parquet row group / CSV write
ROWS_PER_GROUP = 256
#: pose columns of a CSV / Parquet query table
POSITION_COLUMNS = ('x', 'y', 'z')
ORIENTATION_COLUMNS = ('qx', 'qy', 'qz', 'qw')
#: the default time budget of one row (s): a screening wants many answers; UNCERTAIN rows
#: can be checked again alone with a larger budget
DEFAULT_BATCH_TIME_BUDGET = 2.0


class BatchError(CageError, ValueError):
    """A batch that cannot start (bad table, columns, output); one line."""


def _schema():
    import pyarrow as pa

    return pa.schema([
        ('id', pa.string()), ('row', pa.int64()), ('verdict', pa.string()),
        ('certified', pa.bool_()),
        ('free_components', pa.int64()), ('caged_volume', pa.float64()),
        ('compute_time', pa.float64()),
        ('orientations_evaluated', pa.int64()), ('escape_path_length', pa.float64()),
        ('escape_path_poses', pa.int64()), ('detail', pa.string()),
    ])


#: the output columns (see the README): id, row, verdict, certified, free_components,
#: caged_volume (m³), compute_time (s), orientations_evaluated, escape_path_length (m),
#: escape_path_poses, detail
COLUMNS = ('id', 'row', 'verdict', 'certified', 'free_components', 'caged_volume', 'compute_time',
           'orientations_evaluated', 'escape_path_length', 'escape_path_poses', 'detail')


@dataclass(frozen=True)
class BatchJob:
    """
    What every worker needs besides its rows.

    The base scene mapping (paths absolute), the folder the rows' relative paths are relative to,
    and the per-row budgets and overrides.
    """

    base: dict
    base_dir: str | None
    time_budget: float = DEFAULT_BATCH_TIME_BUDGET
    memory_budget: int = DEFAULT_MEMORY_BUDGET
    mode: str | None = None
    orientations: int | None = None


@dataclass(frozen=True)
class BatchRow:
    """
    One input row.

    Its id, its 0-based number, and the scene keys it sets (or the error that made it unreadable).
    """

    id: str  # noqa: A003 - the query table's id column
    row: int
    scene: dict = field(default_factory=dict)
    error: str = ''


@dataclass(frozen=True)
class BatchRecord:
    """One output row (the columns of :data:`COLUMNS`)."""

    id: str  # noqa: A003 - the query table's id column
    row: int
    verdict: str
    certified: bool
    free_components: int
    caged_volume: float
    compute_time: float
    orientations_evaluated: int
    escape_path_length: float
    escape_path_poses: int
    detail: str

    @classmethod
    def of(cls, row: BatchRow, r: CheckResult) -> 'BatchRecord':
        return cls(row.id, row.row, r.verdict.name, r.certified, r.free_components, r.caged_volume,
                   r.compute_time, r.orientations_evaluated, r.escape_path_length,
                   len(r.escape_path),
                   r.detail)

    @classmethod
    def failed(cls, row: BatchRow, reason: str, seconds: float = 0.0) -> 'BatchRecord':
        return cls(row.id, row.row, 'UNKNOWN', False, 0, 0.0, seconds, 0, 0.0, 0,
                   _one_line(reason))


def _one_line(text, limit: int = 1000) -> str:
    line = ' '.join(str(text).split())
    return line if len(line) <= limit else line[:limit - 3] + '...'


# ----------------------------------------------------------------- the workers' side

#: in a worker process: hands built so far, by (hand value, folder); a few, most recent last
_HANDS: OrderedDict = OrderedDict()
_HANDS_LOCK = threading.Lock()


def _cached_hand(spec, base_dir: Path | None, **options):
    from ..model.scene import load_hand_spec

    key = (spec, None if base_dir is None else str(base_dir), repr(sorted(options.items())))
    with _HANDS_LOCK:
        hand = _HANDS.get(key)
        if hand is not None:
            _HANDS.move_to_end(key)
            return hand
    hand = load_hand_spec(spec, base_dir, **options)
    with _HANDS_LOCK:
        _HANDS[key] = hand
        while len(_HANDS) > 4:
            _HANDS.popitem(last=False)
    return hand


def scene_of(job: BatchJob, row: BatchRow) -> dict:
    """
    Return the scene mapping of a row.

    The base scene's keys, replaced by the row's, then the job's ``mode`` / ``orientations``
    overrides.
    """
    data = {**job.base, **row.scene}
    if job.mode is not None:
        data['mode'] = job.mode
    if job.orientations is not None:
        grid = data.get('grid') or {}
        data['grid'] = {**grid,
                        'orientations': job.orientations} if isinstance(grid, dict) else grid
    return data


def check_rows(job: BatchJob, rows: list[BatchRow]) -> list[BatchRecord]:
    """
    Check a chunk of rows (in a worker process, a cluster worker or the driver).

    Each row is parsed as a scene (:func:`cage_ros.model.scene.parse_scene`, with the hand built
    once per process) and answered by :func:`cage_ros.api.answer`.  A row that cannot be
    answered gets its error in ``detail``; no exception leaves this function for one row.
    """
    from ..model.scene import parse_scene

    base_dir = None if job.base_dir is None else Path(job.base_dir)
    out = []
    for row in rows:
        if row.error:
            out.append(BatchRecord.failed(row, row.error))
            continue
        t0 = time.perf_counter()
        try:
            scene = parse_scene(scene_of(job, row), base_dir, load_hand=_cached_hand)
            r = answer(scene.hand, scene.joints, scene.obj, scene.position, scene.orientation,
                       scene.grid, scene.mode, job.time_budget, job.memory_budget)
            out.append(BatchRecord.of(row, r))
        except (CageError, ValueError, TypeError) as exc:
            out.append(BatchRecord.failed(row, exc, time.perf_counter() - t0))
        except MemoryError:
            out.append(BatchRecord.failed(row, 'out of memory', time.perf_counter() - t0))
        except Exception as exc:  # noqa: BLE001 - one row's bug must not stop the batch
            out.append(BatchRecord.failed(row, f'internal error: {type(exc).__name__}: {exc}',
                                          time.perf_counter() - t0))
    return out


def check_rows_in_worker(job: BatchJob, rows: list[BatchRow]) -> list[BatchRecord]:
    """
    :func:`check_rows` in a worker process of the pool or of a cluster.

    The engine runs in that one process (:func:`cage_ros.api.worker_setup`).
    """
    worker_setup()
    return check_rows(job, rows)


# ----------------------------------------------------------------- reading the queries

def table_format(path: Path) -> str:
    """``csv``, ``parquet`` or ``jsonl`` from a file name."""
    name = path.name.lower()
    for suffix, fmt in (('.csv', 'csv'), ('.parquet', 'parquet'), ('.pq', 'parquet'),
                        ('.jsonl', 'jsonl'), ('.ndjson', 'jsonl')):
        if name.endswith(suffix):
            return fmt
    raise BatchError(f'{path}: unknown table format (expected .csv, .parquet or .jsonl)')


def count_rows(path: Path) -> int | None:
    """Rows of the table (for the progress bar): Parquet's metadata, else lines counted."""
    fmt = table_format(path)
    if fmt == 'parquet':
        import pyarrow.parquet as pq

        return pq.ParquetFile(path).metadata.num_rows
    lines = 0
    last = b'\n'
    with open(path, 'rb') as fh:
        while chunk := fh.read(1 << 20):
            lines += chunk.count(b'\n')
            last = chunk[-1:]
    lines += last != b'\n'
    if fmt == 'csv':
        lines -= 1  # the header
    return max(0, lines)


def _csv_batches(path: Path):
    import pyarrow as pa
    import pyarrow.csv as pacsv

    header = table_columns(path, 'csv')
    reader = pacsv.open_csv(path, read_options=pacsv.ReadOptions(block_size=1 << 20),
                            convert_options=pacsv.ConvertOptions(
                                column_types={name: pa.string() for name in header},
                                strings_can_be_null=True))
    for batch in reader:
        yield batch


def _parquet_batches(path: Path):
    import pyarrow.parquet as pq

    yield from pq.ParquetFile(path).iter_batches(batch_size=READ_BATCH)


def _number(value, column: str) -> float | None:
    """Return a cell as a float (None for an empty cell); raises ValueError naming the column."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise ValueError(f"column '{column}': {value!r} is not a number")
    if isinstance(value, (int, float)):
        return float(value)
    text = str(value).strip()
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"column '{column}': {_one_line(text, 40)!r} is not a number") from None


def table_columns(path: Path, fmt: str) -> list[str]:
    """Return the column names of a CSV / Parquet query table (its header / schema)."""
    import csv

    if fmt == 'parquet':
        import pyarrow.parquet as pq

        try:
            return list(pq.ParquetFile(path).schema_arrow.names)
        except Exception as exc:  # noqa: BLE001 - pyarrow's errors for a file that is not Parquet
            raise BatchError(f'{path}: not a readable Parquet file: '
                             f'{_one_line(exc, 200)}') from None
    try:
        with open(path, newline='', encoding='utf-8') as fh:
            header = next(csv.reader(fh), None)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise BatchError(f'{path}: not a readable CSV file: {_one_line(exc, 200)}') from None
    if not header:
        raise BatchError(f'{path}: empty CSV (the first line must name the columns)')
    return header


def check_columns(path: Path, names: list[str], joint_names: Iterable[str]) -> None:
    """Refuse a table whose columns are not ``id``, pose columns or joints of the hand."""
    known = set(joint_names) | {'id'} | set(POSITION_COLUMNS) | set(ORIENTATION_COLUMNS)
    unknown = [c for c in names if c not in known]
    if unknown:
        shown = ', '.join(unknown[:8]) + (
            f', … ({len(unknown)} in all)' if len(unknown) > 8 else ''
        )
        raise BatchError(f"{path.name}: unknown column(s) {shown}: a column is 'id', one of "
                         f"{' '.join(POSITION_COLUMNS + ORIENTATION_COLUMNS)} or a joint of the "
                         'hand')
    if len(set(names)) != len(names):
        raise BatchError(f'{path.name}: a column name appears twice')


def _table_rows(path: Path, fmt: str, base: dict,
                joint_names: Iterable[str]) -> Iterator[BatchRow]:
    """
    Yield the rows of a CSV / Parquet query table as :class:`BatchRow`.

    (streamed; the columns were checked by :func:`check_columns`).
    """
    import pyarrow as pa

    batches = _csv_batches(path) if fmt == 'csv' else _parquet_batches(path)
    known = set(joint_names)
    base_joints = dict(base.get('joints') or {})
    base_pose = base.get('pose') or {}
    base_position = list(base_pose.get('position', [0.0, 0.0, 0.0]))
    base_orientation = list(base_pose.get('orientation', [0.0, 0.0, 0.0, 1.0]))
    n = 0
    while True:
        try:
            batch = next(batches)
        except StopIteration:
            return
        except (pa.ArrowException, OSError) as exc:
            raise BatchError(f'{path.name}: cannot read the rows after row {n}: '
                             f'{_one_line(exc, 300)}') from None
        names = batch.schema.names
        cols = {name: batch.column(name).to_pylist() for name in names}
        ids = cols.pop('id', None)
        joint_cols = [(c, cols[c]) for c in names if c in known]
        pos_cols = [(i, c, cols[c]) for i, c in enumerate(POSITION_COLUMNS) if c in cols]
        ori_cols = [(i, c, cols[c]) for i, c in enumerate(ORIENTATION_COLUMNS) if c in cols]
        for k in range(batch.num_rows):
            rid = str(n) if ids is None or ids[k] is None else str(ids[k])
            try:
                joints = dict(base_joints)
                for c, values in joint_cols:
                    v = _number(values[k], c)
                    if v is not None:
                        joints[c] = v
                position = list(base_position)
                for i, c, values in pos_cols:
                    v = _number(values[k], c)
                    if v is not None:
                        position[i] = v
                orientation = list(base_orientation)
                for i, c, values in ori_cols:
                    v = _number(values[k], c)
                    if v is not None:
                        orientation[i] = v
                yield BatchRow(rid, n, {'joints': joints,
                                        'pose': {'position': position,
                                                 'orientation': orientation}})
            except ValueError as exc:
                yield BatchRow(rid, n, error=str(exc))
            n += 1


def _jsonl_rows(path: Path) -> Iterator[BatchRow]:
    import json

    with open(path, encoding='utf-8', errors='replace') as fh:  # a bad byte spoils one line only
        for n, line in enumerate(fh):
            rid = str(n)
            if not line.strip():
                yield BatchRow(rid, n, error=f'line {n + 1} is empty')
                continue
            try:
                data = json.loads(line)
            except ValueError as exc:
                yield BatchRow(rid, n, error=f'line {n + 1} is not JSON: {exc}')
                continue
            if not isinstance(data, dict):
                yield BatchRow(rid, n,
                               error=f'line {n + 1} is not a JSON object (a scene mapping)')
                continue
            if 'id' in data:
                rid = str(data.pop('id'))
            yield BatchRow(rid, n, data)


def _absolute_paths(data: dict, base_dir: Path) -> dict:
    """
    Return the scene mapping with its ``hand`` URDF, mesh ``file``.

    ``joint_names.renames_file`` and ``packages`` folders made absolute (the rows' relative paths
    are relative to another folder).
    """
    data = dict(data)
    hand = data.get('hand')
    if isinstance(hand, str) and hand != 'paper' and not Path(hand).is_absolute():
        data['hand'] = str(base_dir / hand)
    obj = data.get('object')
    if isinstance(obj, dict) and isinstance(obj.get('file'),
                                            str) and not Path(obj['file']).is_absolute():
        data['object'] = {**obj, 'file': str(base_dir / obj['file'])}
    names = data.get('joint_names')
    if (isinstance(names, dict) and isinstance(names.get('renames_file'), str)
            and not Path(names['renames_file']).is_absolute()):
        data['joint_names'] = {**names, 'renames_file': str(base_dir / names['renames_file'])}
    packages = data.get('packages')
    if isinstance(packages, dict):
        data['packages'] = {
            k: str(base_dir / v) if isinstance(v, str) and not Path(v).is_absolute() else v
            for k, v in packages.items()
        }
    return data


# ----------------------------------------------------------------- writing the results

def output_format(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        return fmt
    return 'csv' if path.name.lower().endswith('.csv') else 'parquet'


def read_table(path: str | Path):
    """Return an output table (Parquet or CSV) as a ``pyarrow.Table`` of :func:`_schema` types."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    path = Path(path)
    schema = _schema()
    if output_format(path, None) == 'csv':
        return pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
            column_types={f.name: f.type for f in schema}, strings_can_be_null=False,
            quoted_strings_can_be_null=False))
    return pq.read_table(path).cast(schema)


class ResultWriter:
    """
    Writes :class:`BatchRecord` rows to ``OUT.partial``.

    :meth:`close` finishes the file and renames it to ``OUT``. With ``resume``, an existing
    ``OUT``'s rows are copied first (row group by row group) and their ids are :attr:`done`.
    """

    def __init__(self, path: Path, fmt: str, resume: bool, rows_per_group: int = ROWS_PER_GROUP):
        self.path = Path(path)
        self.fmt = fmt
        self.partial = self.path.with_name(self.path.name + '.partial')
        self.rows_per_group = rows_per_group
        self.schema = _schema()
        self.buffer: list[BatchRecord] = []
        self.done: set[str] = set()
        self.kept = 0
        self.written = 0
        self._writer = None
        if self.path.exists() and not resume:
            raise BatchError(f'output {self.path} exists: pass --resume to continue it, or remove '
                             'it')
        if not self.path.parent.is_dir():
            raise BatchError(f'output folder {self.path.parent} does not exist')
        self._open()
        if resume and self.path.exists():
            self._copy_existing()

    def _open(self) -> None:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        if self.fmt == 'csv':
            self._writer = pacsv.CSVWriter(str(self.partial), self.schema)
        else:
            self._writer = pq.ParquetWriter(str(self.partial), self.schema)

    def _copy_existing(self) -> None:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        try:
            if self.fmt == 'csv':
                batches = pacsv.open_csv(self.path, convert_options=pacsv.ConvertOptions(
                    column_types={f.name: f.type for f in self.schema}, strings_can_be_null=False,
                    quoted_strings_can_be_null=False))
            else:
                batches = pq.ParquetFile(self.path).iter_batches(batch_size=READ_BATCH * 8)
            for batch in batches:
                import pyarrow as pa

                table = pa.Table.from_batches([batch]).select(list(COLUMNS)).cast(self.schema)
                ids = table.column('id').to_pylist()
                self.done.update(ids)
                self.kept += len(ids)
                self._writer.write_table(table)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is the same to a user
            self._abort()
            raise BatchError(f'--resume: cannot read the existing output {self.path}: '
                             f'{type(exc).__name__}: {_one_line(exc, 200)}') from None

    def write(self, records: Iterable[BatchRecord]) -> None:
        self.buffer.extend(records)
        if len(self.buffer) >= self.rows_per_group:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa

        if not self.buffer or self._writer is None:
            return
        columns = {name: [getattr(r, name) for r in self.buffer] for name in COLUMNS}
        self._writer.write_table(pa.table(columns, schema=self.schema))
        self.written += len(self.buffer)
        self.buffer.clear()

    def close(self) -> None:
        """Write what is buffered, finish the file and rename it to ``OUT``."""
        if self._writer is None:
            return
        try:
            self.flush()
        finally:
            self._writer.close()
            self._writer = None
        os.replace(self.partial, self.path)

    def _abort(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        try:
            self.partial.unlink()
        except OSError:
            pass


# ----------------------------------------------------------------- progress

class Progress:
    """
    ``checked N/T rows  R rows/s  ETA …`` on stderr.

    Redrawn in place on a terminal, else a line every ``interval`` seconds.
    """

    def __init__(self, total: int | None, enabled: bool, stream=None, interval: float = 5.0):
        self.total = total
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.interval = interval if not self.tty else 0.2
        self.t0 = time.monotonic()
        self.last = 0.0
        self.done = 0
        self.skipped = 0

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        rate = self.done / elapsed
        total = '?' if self.total is None else str(self.total)
        text = f'checked {self.done + self.skipped}/{total} rows  {rate:.1f} rows/s'
        if self.total is not None and rate > 0:
            left = max(0, self.total - self.done - self.skipped) / rate
            text += f'  ETA {int(left // 3600)}:{int(left % 3600 // 60):02d}:{int(left % 60):02d}'
        return text

    def update(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last < self.interval:
            return
        self.last = now
        if self.tty:
            self.stream.write('\r' + self.line() + '   ')
        else:
            self.stream.write(self.line() + '\n')
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write(('\r' if self.tty else '') + self.line() + '\n')
            self.stream.flush()


# ----------------------------------------------------------------- runners

class LocalRunner:
    """
    Chunks of rows on this machine.

    In this process (``workers == 1``) or on the engine's worker pool
    (:func:`cage_ros.api.map_in_pool`).
    """

    def __init__(self, workers: int | None = None):
        from ..engine import parallel

        self.workers = parallel.worker_count() if workers is None else max(1, int(workers))

    def describe(self) -> str:
        return f"{self.workers} local worker process{'es' if self.workers > 1 else ''}" \
            if self.workers > 1 else 'this process'

    def map(self, job: BatchJob,  # noqa: A003 - like Executor.map
            chunks: Iterable[list[BatchRow]]) -> Iterator[list[BatchRecord]]:
        if self.workers <= 1:
            for chunk in chunks:
                yield check_rows(job, chunk)
            return
        lost = lambda chunk, why: [BatchRecord.failed(r, why) for r in chunk]  # noqa: E731
        yield from map_in_pool(check_rows_in_worker, job, chunks, self.workers, on_lost=lost)

    def close(self, interrupted: bool = False) -> None:
        if interrupted:
            from ..engine import parallel

            parallel.shutdown(wait=False)


class DaskRunner:
    """
    Chunks of rows on a Dask cluster (``tcp://scheduler:8786``).

    Each chunk is one task, run by :func:`check_rows` on a worker (which builds the hand once and
    keeps it); the scheduler re-runs the tasks of a worker that dies. Results come back in input
    order, at most ``window`` chunks in flight.
    """

    def __init__(self, address: str, timeout: float = 30.0):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - distributed is in requirements.lock
            raise BatchError(f'--cluster needs dask distributed: {exc}') from None
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise BatchError(f'cannot reach the Dask scheduler at {address}: '
                             f'{_one_line(exc, 200)}') from None
        self.address = address

    def describe(self) -> str:
        n = sum(self.client.nthreads().values())
        return f'Dask cluster {self.address} ({len(self.client.nthreads())} workers, {n} threads)'

    def map(self, job: BatchJob,  # noqa: A003 - like Executor.map
            chunks: Iterable[list[BatchRow]]) -> Iterator[list[BatchRecord]]:
        from collections import deque
        from itertools import islice

        from distributed.scheduler import KilledWorker

        pending: deque = deque()
        it = iter(chunks)
        try:
            while True:
                window = max(4,
                             3 * sum(self.client.nthreads().values()))  # workers may come and go
                for chunk in islice(it, max(0, window - len(pending))):
                    pending.append((chunk,
                                    self.client.submit(check_rows_in_worker, job, chunk,
                                                       pure=False)))
                if not pending:
                    return
                chunk, future = pending.popleft()
                try:
                    yield future.result()
                except KilledWorker as exc:
                    yield [BatchRecord.failed(r,
                                              "the cluster lost this row's worker too often: "
                                              f'{exc}')
                           for r in chunk]
                finally:
                    future.release()
        finally:
            for _, f in pending:
                f.cancel()

    def close(self, interrupted: bool = False) -> None:
        self.client.close()


# ----------------------------------------------------------------- the batch

@dataclass
class BatchSummary:
    """
    What a run did.

    Rows checked now, rows kept from an earlier run, verdict counts, seconds, and whether it was
    interrupted.
    """

    output: Path
    checked: int
    kept: int
    counts: dict[str, int]
    seconds: float
    interrupted: bool = False

    @property
    def rate(self) -> float:
        return self.checked / self.seconds if self.seconds > 0 else 0.0

    def line(self) -> str:
        counts = ', '.join(f'{k} {v}' for k, v in sorted(self.counts.items()))
        kept = f' ({self.kept} kept from the earlier run)' if self.kept else ''
        return (f'{self.checked} rows checked in {self.seconds:.1f} s ({self.rate:.1f} '
                f'rows/s){kept}: '
                f"{counts or 'nothing to do'} -> {self.output}")


def load_job(queries: Path, scene: Path | None, time_budget: float, mode: str | None,
             orientations: int | None, memory_budget: int = DEFAULT_MEMORY_BUDGET):
    """Return the :class:`BatchJob` and the input rows of a batch (validated before any check)."""
    from ..model.scene import load_scene, SceneError

    fmt = table_format(queries)
    if not queries.is_file():
        raise BatchError(f'query table not found: {queries}')
    base: dict = {}
    hand = None
    if scene is not None:
        s = load_scene(scene)
        base = _absolute_paths(s.raw, s.source.parent.resolve())
        hand = s.hand
    elif fmt != 'jsonl':
        raise BatchError('a CSV or Parquet query table needs --scene BASE.yaml (hand, object, '
                         'grid, mode)')
    if not (math.isfinite(time_budget) and time_budget > 0):
        raise BatchError(f'--time-budget must be a number of seconds > 0, got {time_budget}')
    if mode is not None and mode not in ('nominal', 'certified'):
        raise BatchError(f'--mode must be nominal or certified, got {mode}')
    if orientations is not None:
        from ..engine.orientations import VALID_SIZES

        if orientations not in VALID_SIZES:
            raise SceneError(f'--orientations must be one of {list(VALID_SIZES)}, got '
                             f'{orientations}')
    if fmt == 'jsonl':
        job = BatchJob(base, str(queries.resolve().parent), time_budget, memory_budget, mode,
                       orientations)
        rows = _jsonl_rows(queries)
    else:
        job = BatchJob(base, str(scene.resolve().parent), time_budget, memory_budget, mode,
                       orientations)
        check_columns(queries, table_columns(queries, fmt), hand.joint_names)
        rows = _table_rows(queries, fmt, base, hand.joint_names)
    return job, rows


def run_batch(queries: str | Path, output: str | Path, *, scene: str | Path | None = None,
              output_format_name: str | None = None, cluster: str | None = None,
              workers: int | None = None, resume: bool = False, chunk_size: int = 4,
              time_budget: float = DEFAULT_BATCH_TIME_BUDGET, mode: str | None = None,
              orientations: int | None = None, progress: bool | None = None,
              on_chunk: Callable[[int], None] | None = None) -> BatchSummary:
    """
    Run a batch (see the module docstring); returns its :class:`BatchSummary`.

    ``on_chunk(rows_done)`` is called after each chunk is written (tests use it).  Raises
    :class:`BatchError` / ``SceneError`` before anything is checked for bad input; on
    ``KeyboardInterrupt`` (Ctrl-C, and SIGTERM in the main thread) the output is closed,
    complete and readable, and the summary says ``interrupted``.
    """
    queries, output = Path(queries), Path(output)
    t0 = time.perf_counter()
    job, rows = load_job(queries, None if scene is None else Path(scene), time_budget, mode,
                         orientations)
    fmt = output_format(output, output_format_name)
    if output.resolve() == queries.resolve():
        raise BatchError('the output must not be the query table')
    total = count_rows(queries)
    writer = ResultWriter(output, fmt, resume)
    runner = None
    counts: dict[str, int] = {}
    interrupted = False
    bar = Progress(total, sys.stderr.isatty() if progress is None else progress)
    bar.skipped = writer.kept
    old_term = None
    if threading.current_thread() is threading.main_thread():
        def _term(signum, frame):
            raise KeyboardInterrupt
        old_term = signal.signal(signal.SIGTERM, _term)
    try:
        runner = DaskRunner(cluster) if cluster else LocalRunner(workers)
        for records in runner.map(job,
                                  chunked((r for r in rows if r.id not in writer.done),
                                          max(1, int(chunk_size)))):
            writer.write(records)
            for r in records:
                counts[r.verdict] = counts.get(r.verdict, 0) + 1
            bar.update(len(records))
            if on_chunk is not None:
                on_chunk(bar.done)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        try:
            writer.close()
        finally:
            bar.close()
            if runner is not None:
                runner.close(interrupted)
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
    return BatchSummary(output, bar.done, writer.kept, counts, time.perf_counter() - t0,
                        interrupted)


def add_parser(sub) -> None:
    p = sub.add_parser('batch',
                       help='check a table of queries (CSV, Parquet, JSON Lines) against a base '
                            'scene',
                       description='Check every row of a query table against a base scene; '
                                   'writes one output row per input row (see the README: Batch '
                                   'screening).')
    p.add_argument('queries',
                   help='query table: .csv or .parquet (joint columns, x y z qx qy qz qw, id), '
                        'or .jsonl (one scene mapping per line)')
    p.add_argument('--scene',
                   help='base scene YAML (hand, object, pose, grid, mode); required for '
                        'CSV/Parquet')
    p.add_argument('-o', '--output', help='output table (default: QUERIES with .cage.parquet)')
    p.add_argument('--format', choices=('parquet', 'csv'),
                   help='output format (default: from -o, else parquet)')
    p.add_argument('--resume', action='store_true',
                   help='keep the rows already in the output, check the rest')
    p.add_argument('--cluster', metavar='ADDRESS',
                   help='a Dask scheduler, e.g. tcp://head:8786 (default: this machine)')
    p.add_argument('--workers', type=int,
                   help='local worker processes (default: CAGE_ROS_WORKERS or the CPUs, at most '
                        '4)')
    p.add_argument('--chunk-size', type=int, default=4, help='rows per task (default 4)')
    p.add_argument('--time-budget', type=float, default=DEFAULT_BATCH_TIME_BUDGET,
                   help='seconds one certified row may take (default '
                        f'{DEFAULT_BATCH_TIME_BUDGET})')
    p.add_argument('--mode', choices=('nominal', 'certified'), help="override the scenes' mode")
    p.add_argument('--orientations', type=int,
                   help='override grid.orientations (72, 576, 4608, 36864)')
    p.add_argument('--progress', action=argparse_bool(), default=None,
                   help='progress on stderr (default: when stderr is a terminal)')
    p.set_defaults(func=cmd_batch)


def argparse_bool():
    import argparse

    return argparse.BooleanOptionalAction


def cmd_batch(args) -> int:
    queries = Path(args.queries)
    if args.output:
        output = Path(args.output)
    else:
        suffix = '.cage.csv' if args.format == 'csv' else '.cage.parquet'
        output = queries.with_name(queries.name.rsplit('.', 1)[0] + suffix)
    summary = run_batch(queries, output, scene=args.scene, output_format_name=args.format,
                        cluster=args.cluster, workers=args.workers, resume=args.resume,
                        chunk_size=args.chunk_size, time_budget=args.time_budget, mode=args.mode,
                        orientations=args.orientations, progress=args.progress)
    print(summary.line())
    if summary.interrupted:
        print(f'interrupted: {summary.checked + summary.kept} rows are in {summary.output}; '
              'run the same command with --resume to check the rest', file=sys.stderr)
        return 130
    return 0
