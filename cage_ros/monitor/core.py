"""
The live caging monitor without ROS: state, scheduling, cache and statistics.

:class:`CageMonitor` holds everything ``cage_node`` knows and decides — the merged joint
state with its per-joint stamps, the object's pose, the configuration, the counters — and
runs the monitor worker.  It imports no ROS module: the node (:mod:`cage_ros.ros.node`)
converts messages into the plain arguments of :meth:`CageMonitor.take_joint_state`,
:meth:`~CageMonitor.take_object_pose`, :meth:`~CageMonitor.take_object` and
:meth:`~CageMonitor.answer`, and turns what the monitor hands to its :class:`Outputs` back
into messages — as tf2_ros's ``TransformListener`` forwards into the ROS-free
``BufferCore``.  What is accepted and refused is stated once, in
:mod:`cage_ros.monitor.intake`.

Scheduling
----------
The intake only merges the newest input into the state, marks it *dirty* and wakes the
worker; the worker takes a snapshot of the *newest* state whenever it is free, so there is
never a queue of stale work.  Motions below ``joint_tolerance`` / ``pose_tolerance`` cause
no recomputation.  In certified mode with ``0 < quick_time_budget < time_budget`` a new
state is first answered with ``quick_time_budget``; an UNCERTAIN quick answer is computed
again with ``time_budget`` (counted in ``refinements``, published with the same stamp) while
no newer state beyond the tolerances has arrived — the refinement is abandoned as soon as
one does, and owed again should the hand come back.  A computation that raises publishes
UNKNOWN with the reason; the worker survives, forgets the failed inputs and computes the
next state (at most one retry per :data:`ERROR_RETRY_S`), even if it is unchanged.

Results are kept in a small LRU (:data:`RESULT_CACHE_SIZE`) keyed by every input of a
computation, shared by the worker and the service.  Service calls compute in daemon
threads (:meth:`CageMonitor.answer`): at most ``max_concurrent_queries`` at once and at
most ``max_queued_queries`` accepted (running or waiting); more are refused as busy.
:meth:`CageMonitor.stop` abandons every computation at its next progress step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
import math
import threading
import time
import traceback

import numpy as np

from .intake import (
    check_stamp,
    IntakeError,
    joint_update,
    max_joint_change,
    MAX_JOINT_NAMES,
    OutOfLimitsError,
    pose_change,
    Refusal,
    request_grid,
    short_list,
    STAMP_FUTURE_WARN_NS,
    stamp_order,
    what_if_joints,
)
from .params import build_config, ConfigError, NodeConfig, VOXEL_RANGE
from ..engine.cache import Cache
from ..engine.errors import CageError
from ..engine.objects import ShapeError
from ..engine.query import check_cage
from ..engine.result import CageResult, GridSpec, QueryError
from ..model import joint_names
from ..model.hand import HandError

#: seconds between repeats of the same throttled warning
WARN_THROTTLE_S = 5.0
#: most results kept for reuse (identical inputs are answered from here)
RESULT_CACHE_SIZE = 16
#: after an unexpected error in the monitor, wait at least this long (s) before computing again
ERROR_RETRY_S = 0.5
#: longest exception text quoted in a verdict or refusal (characters)
MAX_ERROR_CHARS = 300


class Cancelled(BaseException):
    """
    Raised from the engine's progress callback to abandon a computation.

    A ``BaseException`` (like ``KeyboardInterrupt``) so that the engine's own
    ``except Exception`` fallbacks do not swallow it and carry on.
    """


@dataclass
class Snapshot:
    """The monitor's inputs at one moment (copied under the lock)."""

    config: NodeConfig
    joints: dict
    stamp_ns: int
    received: float  # time.monotonic() when the newest joint state was accepted
    position: np.ndarray
    orientation: np.ndarray
    #: time.monotonic() of the newest input in this snapshot (a joint state, an object pose,
    #: a parameter change): what its verdict's latency is measured from
    changed: float = math.nan


@dataclass
class Stats:
    """The monitor's counters and the last computation's figures (on ``/diagnostics``)."""

    joint_states_accepted: int = 0
    joint_states_refused: int = 0  # all refusals, the late ones included
    joint_states_late: int = 0  # refused as out of order (stamp_order 'late')
    joint_states_ignored: int = 0  # valid, but none of the hand's joints (another robot's)
    joint_states_clamped: int = 0
    joint_states_out_of_limits: int = 0  # refused: a position beyond its limits + tolerance
    stamp_resets: int = 0  # accepted steps back in time (bag loop, simulation reset)
    stamps_in_future: int = 0  # accepted stamps ahead of the node's clock
    object_poses_accepted: int = 0
    object_poses_refused: int = 0
    objects_accepted: int = 0  # objects taken from ~/object and ~/object_mesh
    objects_refused: int = 0
    last_refusal: str = ''  # why the last joint state, object pose or object was refused
    computations: int = 0
    refinements: int = 0  # UNCERTAIN quick answers computed again with the full time budget
    computations_failed: int = 0
    internal_errors: int = 0  # unexpected exceptions caught (monitor, callbacks, service)
    markers_failed: int = 0
    cache_hits: int = 0
    queries_answered: int = 0
    queries_refused: int = 0
    queries_in_flight: int = 0
    last_compute_time: float = math.nan
    last_latency: float = math.nan
    last_verdict: str = 'UNKNOWN'
    last_detail: str = ''
    last_error: str = ''
    last_error_time: float | None = None
    last_failed: bool = False
    verdict_changes: int = (
        0  # computed verdicts that differ from the one before (each logged once)
    )

    def copy(self) -> 'Stats':
        return Stats(**self.__dict__)


class Outputs:
    """
    Where the monitor's results go; the node publishes them, tests record them.

    ``verdict`` gets a computed result, ``unknown`` an UNKNOWN verdict's detail, ``markers``
    the picture of a result (only with ``publish_markers``; an exception from it is counted
    in ``markers_failed`` and does not replace the verdict).  Stamps are integer ns.
    """

    def verdict(self, result: CageResult, config: NodeConfig, stamp_ns: int) -> None:
        pass

    def unknown(self, detail: str, config: NodeConfig, stamp_ns: int) -> None:
        pass

    def markers(self, result: CageResult, geometry, snapshot: Snapshot) -> None:
        pass


class Log:
    """
    The monitor's logger.

    The methods of an rclpy logger it uses (``info``, ``warning``, ``error`` with
    ``throttle_duration_sec``). This default keeps ``(level, text)`` pairs in :attr:`lines` (the
    last 1000) and does not throttle.
    """

    def __init__(self):
        self.lines: list[tuple[str, str]] = []

    def _add(self, level: str, text: str) -> None:
        self.lines.append((level, text))
        del self.lines[:-1000]

    def info(self, text, **_kw):
        self._add('info', text)

    def warning(self, text, **_kw):
        self._add('warning', text)

    def error(self, text, **_kw):
        self._add('error', text)


@dataclass(frozen=True)
class Request:
    """
    A ``~/check_cage`` request in plain terms (the node converts the message).

    ``position`` / ``orientation``: the object's pose in the base frame, checked
    (:func:`~cage_ros.monitor.intake.pose_in_base`).  ``names``, ``positions``, ``velocity``,
    ``effort``: the request's ``joint_state`` arrays; ``stamp``: its ``header.stamp`` (returned as
    it is for a what-if query).  ``make_object``: ``None`` for the monitored object, else a
    function returning ``(ObjectShape, key, note)`` (it may raise :class:`Refusal`).
    ``orientation_samples`` and ``voxel_size``: 0 for the node's setting.
    """

    position: np.ndarray
    orientation: np.ndarray
    names: Sequence[str] = ()
    positions: Sequence[float] = ()
    velocity: Sequence[float] = ()
    effort: Sequence[float] = ()
    stamp: object = None
    make_object: Callable | None = None
    orientation_samples: int = 0
    voxel_size: float = 0.0
    nominal: bool = False
    #: a request mesh with this many vertices but no triangles (ignored, with a note)
    mesh_vertices_without_triangles: int = 0


@dataclass(frozen=True)
class Query:
    """A validated request with its defaults resolved (:meth:`CageMonitor.prepare_query`)."""

    joints: dict
    obj: object
    obj_key: tuple
    position: np.ndarray
    orientation: np.ndarray
    grid: GridSpec
    mode: str
    stamp: object  # the request's stamp (what-if), or None: use stamp_ns
    stamp_ns: int
    notes: str


@dataclass(frozen=True)
class Answer:
    """What :meth:`CageMonitor.answer` returns: ``success`` with a result, or the refusal."""

    success: bool
    message: str
    config: NodeConfig
    result: CageResult | None = None
    query: Query | None = None


class CageMonitor:
    """
    The live caging monitor's state and worker (see the module docstring).

    ``clock_ns``: the node's clock (ns; ROS time, maybe simulated) — a zero stamp means
    its "now".  ``outputs`` and ``log``: see :class:`Outputs` and :class:`Log`.  The worker
    starts with :meth:`start`; :meth:`stop` ends it.  Every method is thread-safe.
    """

    def __init__(self, config: NodeConfig, outputs: Outputs | None = None, log=None,
                 clock_ns: Callable[[], int] = time.time_ns):
        self._config = config
        self.outputs = outputs if outputs is not None else Outputs()
        self.log = log if log is not None else Log()
        self._clock_ns = clock_ns
        self._cond = threading.Condition()
        self._stopping = threading.Event()
        self._changed_at = math.nan
        self._dirty_flag = False
        self._joints: dict[str, float] = {}
        self._joint_stamps: dict[str, int] = {}  # newest stamp applied to each joint (ns)
        self._stamp_ns = 0
        self._retry_at = 0.0  # monotonic time before which the monitor does not compute again
        self._received: float | None = None
        self._position = config.position.copy()
        self._orientation = config.orientation.copy()
        self._stats = Stats()
        self._cache = Cache(max_items=RESULT_CACHE_SIZE)  # results by every input (cache_key)
        self._last_inputs: tuple | None = None  # (version, joints, position, orientation)
        self._last_unknown_detail: str | None = None
        self._unknown_names = joint_names.UnknownNames()  # names not of the hand, reported once
        self._query_slots = threading.BoundedSemaphore(config.max_concurrent_queries)
        self._worker: threading.Thread | None = None

    # ------------------------------------------------------------------ state, read

    @property
    def config(self) -> NodeConfig:
        return self._config

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    def joint_positions(self) -> dict[str, float]:
        """Return the merged joint positions received so far (hand joints only), a copy."""
        with self._cond:
            return dict(self._joints)

    def stats(self) -> Stats:
        """Counters and the last computation's figures, a copy."""
        with self._cond:
            return self._stats.copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the monitored object's ``(position, orientation)`` in the base frame, copies."""
        with self._cond:
            return self._position.copy(), self._orientation.copy()

    def latest_stamp_ns(self) -> int:
        """Stamp (ns) of the newest joint state accepted (0 before any)."""
        with self._cond:
            return self._stamp_ns

    def clear_joints(self) -> None:
        """Forget every joint position and stamp received (as before the first message)."""
        with self._cond:
            self._joints.clear()
            self._joint_stamps.clear()

    # ------------------------------------------------------------------ the worker

    def start(self) -> None:
        """Start the monitor worker (a daemon thread)."""
        self._worker = threading.Thread(target=self._worker_loop, name='cage_monitor', daemon=True)
        self._worker.start()

    @property
    def worker(self) -> threading.Thread | None:
        return self._worker

    def stop(self) -> None:
        """Abandon running computations and stop the worker (idempotent, any thread)."""
        if not self._stopping.is_set():
            self._stopping.set()
            with self._cond:
                self._cond.notify_all()

    def join(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for the worker to end (after :meth:`stop`)."""
        worker = self._worker
        if worker is not None and worker.is_alive() and worker is not threading.current_thread():
            worker.join(timeout=timeout)

    def _mark_dirty(self) -> None:
        """
        Note that an input changed (under ``_cond``).

        The worker computes again; the verdict's latency is measured from the newest input it
        answers, not from the last joint state.
        """
        self._dirty_flag = True
        self._changed_at = time.monotonic()
        self._cond.notify_all()

    # ------------------------------------------------------------------ configuration

    def set_config(self, cfg: NodeConfig, changed: Sequence[str] = ()) -> None:
        """
        Use a new configuration.

        Use ``cfg`` (from :func:`cage_ros.monitor.params.build_config`; ``changed``: the
        parameters that changed): joints the new hand does not have are forgotten, and a
        changed ``object_position`` / ``object_orientation`` moves the object there.
        """
        with self._cond:
            hand_changed = cfg.hand is not self._config.hand
            if hand_changed or cfg.names != self._config.names:
                self._unknown_names.clear()
            self._config = cfg
            if hand_changed:
                keep = set(cfg.hand.joint_names)
                self._joints = {k: q for k, q in self._joints.items() if k in keep}
                self._joint_stamps = {k: t for k, t in self._joint_stamps.items() if k in keep}
            if {'object_position', 'object_orientation'} & set(changed):
                self._position = cfg.position.copy()
                self._orientation = cfg.orientation.copy()
            self._mark_dirty()

    def change_parameters(self, changed: dict) -> str | None:
        """
        Build the configuration with ``changed`` parameter values and use it.

        Returns ``None``, or why the change is refused (nothing is changed then).
        """
        values = dict(self._config.values)
        values.update(changed)
        try:
            cfg = build_config(values, previous=self._config)
        except ConfigError as exc:
            self.log.warning(f'parameter change refused: {exc}')
            return str(exc)
        except Exception as exc:  # a bug must not take the parameter service down
            self.log.error(f'parameter change refused (internal error): {exc!r}')
            return f'internal error: {exc!r}'
        self.set_config(cfg, changed)
        self.log.info(f"parameters changed: {', '.join(sorted(changed))}")
        return None

    # ------------------------------------------------------------------ intake

    def take_joint_state(self, names: Sequence[str], positions: Sequence[float],
                         velocity: Sequence[float] = (), effort: Sequence[float] = (),
                         stamp=None) -> tuple[str, str]:
        """
        Apply one joint state (the rules: :mod:`cage_ros.monitor.intake`).

        ``stamp``: the message's ``header.stamp`` (anything with ``sec`` and ``nanosec``;
        ``None`` is a zero stamp).  Returns ``(outcome, reason)``: outcome ``'accepted'``,
        ``'ignored'`` (none of the hand's joints) or ``'refused'`` (the state is unchanged);
        reason says why ('' when accepted without remark).  Warnings are throttled; every
        outcome is counted.
        """
        cfg = self._config
        try:
            mapped = cfg.names.apply(names) if len(names) <= MAX_JOINT_NAMES else names
            update = joint_update(mapped, positions, cfg.limits, velocity, effort,
                                  tolerance=cfg.limit_tolerance)
            stamp_ns = check_stamp(stamp) if stamp is not None else 0
        except (IntakeError, joint_names.JointNameError) as exc:
            if isinstance(exc, OutOfLimitsError):
                with self._cond:
                    self._stats.joint_states_out_of_limits += 1
            return self._refuse_joint_state(f'joint_states: {exc}')
        unknown = update.ignored and self._unknown_names.report(update.ignored,
                                                                cfg.hand.joint_names)
        if unknown:
            self.log.warning(f'joint_states: {unknown}; map names with the joint_renames, '
                             'joint_renames_file, joint_strip_prefix, joint_add_prefix parameters')
        if not update.positions:
            with self._cond:
                self._stats.joint_states_ignored += 1
                none_yet = not self._joints
            if none_yet:  # a hint for mismatched names; silent once the hand's joints arrive
                self.log.warning(
                    f'joint_states: a message naming {short_list(names, 4)} has none of the '
                    "hand's "
                    f'joints ({short_list(cfg.hand.joint_names, 4)}); ignored',
                    throttle_duration_sec=WARN_THROTTLE_S)
            return 'ignored', "none of the hand's joints"
        now_ns = self._clock_ns()
        if stamp_ns == 0:
            stamp_ns = now_ns
        notes = []
        if update.clamped:
            notes.append(f'position(s) of {short_list(update.clamped)} outside the URDF limits; '
                         'clamped into them')
        ahead = False
        with self._cond:
            newest = max(
                (self._joint_stamps[j] for j in update.positions if j in self._joint_stamps),
                default=None,
            )
            order = stamp_order(stamp_ns, newest)
            if order == 'late':
                self._stats.joint_states_late += 1
            else:
                self._joints.update(update.positions)
                for j in update.positions:
                    self._joint_stamps[j] = stamp_ns
                self._stamp_ns = stamp_ns
                self._received = time.monotonic()
                s = self._stats
                s.joint_states_accepted += 1
                s.joint_states_clamped += bool(update.clamped)
                s.stamp_resets += order == 'reset'
                ahead = now_ns > 0 and stamp_ns - now_ns > STAMP_FUTURE_WARN_NS
                s.stamps_in_future += ahead
                self._mark_dirty()
        if order == 'late':
            return self._refuse_joint_state(
                f'joint_states: stamp {stamp_ns * 1e-9:.9f} s is {(newest - stamp_ns) * 1e-9:.3f} '
                's older '
                'than the newest state already applied to these joints: a late (out-of-order) '
                'message; '
                'dropped, the newer state is kept')
        if order == 'reset':
            notes.append(f'stamp jumped back by {(newest - stamp_ns) * 1e-9:.3f} s: taken as a '
                         'clock reset '
                         '(a bag replayed in a loop, a simulation reset); accepted')
        if ahead:
            notes.append(f"stamp is {(stamp_ns - now_ns) * 1e-9:.3f} s ahead of the node's clock "
                         '(clocks not synchronised, or use_sim_time differs from the '
                         "publisher's); accepted")
        for note in notes:
            self.log.warning(f'joint_states: {note}', throttle_duration_sec=WARN_THROTTLE_S)
        return 'accepted', '; '.join(notes)

    def _refuse_joint_state(self, reason: str) -> tuple[str, str]:
        with self._cond:
            self._stats.joint_states_refused += 1
            self._stats.last_refusal = reason
        self.log.warning(reason, throttle_duration_sec=WARN_THROTTLE_S)
        return 'refused', reason

    def take_object_pose(self, pose: Callable[[NodeConfig], tuple]) -> tuple[str, str]:
        """
        Move the monitored object to ``pose(config)``.

        ``(position, orientation)`` in the base frame, checked by
        :func:`~cage_ros.monitor.intake.pose_in_base`, which raises :class:`Refusal`. Returns
        ``(outcome, reason)`` as :meth:`take_joint_state` does.
        """
        cfg = self._config
        try:
            position, orientation = pose(cfg)
        except Refusal as exc:
            with self._cond:
                self._stats.object_poses_refused += 1
                self._stats.last_refusal = str(exc)
            self.log.warning(str(exc), throttle_duration_sec=WARN_THROTTLE_S)
            return 'refused', str(exc)
        with self._cond:
            self._position, self._orientation = position, orientation
            self._stats.object_poses_accepted += 1
            self._mark_dirty()
        return 'accepted', ''

    def take_object(self, make_object: Callable[[], tuple], topic: str) -> tuple[str, str]:
        """
        Make ``make_object()``.

        ``(ObjectShape, key, note)``, converted from ``topic``'s message; it may raise
        ``ShapeError`` — the monitored object. Returns ``(outcome, reason)`` as
        :meth:`take_joint_state` does.  A refused object changes nothing (the old one stays); the
        reason goes to the log and to ``last_refusal``.
        """
        cfg = self._config
        note = ''
        try:
            obj, key, note = make_object()
            new = build_config(cfg.values, previous=cfg, object_override=(obj, ('topic',) + key))
        except (ShapeError, ConfigError) as exc:
            text = str(exc) if str(exc).startswith(topic) else f'{topic}: {exc}'
            reason = f'{text}; the monitored object ({cfg.obj.source}) is kept'
            with self._cond:
                self._stats.objects_refused += 1
                self._stats.last_refusal = reason
            self.log.warning(reason, throttle_duration_sec=WARN_THROTTLE_S)
            return 'refused', reason
        with self._cond:
            self._config = new
            self._stats.objects_accepted += 1
            self._mark_dirty()
        self.log.info(f'monitored object replaced from {topic}: {obj.source}'
                      + (f' ({note})' if note else ''))
        return 'accepted', note

    def internal_error(self, where: str, exc: BaseException) -> str:
        """Count and log an unexpected exception (with its traceback); returns its text."""
        text = exc_text(exc)
        with self._cond:
            self._stats.internal_errors += 1
            self._stats.last_error = f'{where}: internal error: {text}'
            self._stats.last_error_time = time.monotonic()
        if not self._stopping.is_set():
            self.log.error(f'{where}: internal error: {text}\n{traceback.format_exc(limit=8)}',
                           throttle_duration_sec=WARN_THROTTLE_S)
        return text

    def count_marker_failure(self) -> None:
        with self._cond:
            self._stats.markers_failed += 1

    # ------------------------------------------------------------------ the monitor worker

    def _worker_loop(self) -> None:
        """Run the monitor worker: compute the newest state whenever there is one; never die."""
        while not self._stopping.is_set():
            try:
                snap = self._next_snapshot()
                if snap is None:
                    return
                try:
                    self._monitor_step(snap)
                except Cancelled:
                    continue
                except BaseException as exc:
                    # a bug (any exception, SystemExit too): report, keep serving
                    if self._stopping.is_set():
                        return
                    text = self.internal_error('monitor', exc)
                    self._last_inputs = None  # the next state is computed, even if unchanged
                    with self._cond:
                        self._retry_at = time.monotonic() + ERROR_RETRY_S
                    self._record_failure(f'internal error in the monitor: {text}', snap)
            except Exception:  # the reporting itself failed: the thread must still not die
                if self._stopping.is_set():
                    return
                with self._cond:
                    self._cond.wait(ERROR_RETRY_S)

    def _next_snapshot(self) -> Snapshot | None:
        """Wait for a new state (and the end of an error back-off); ``None`` when stopping."""
        with self._cond:
            while True:
                self._cond.wait_for(lambda: self._dirty_flag or self._stopping.is_set())
                if self._stopping.is_set():
                    return None
                pause = self._retry_at - time.monotonic()
                if pause <= 0:
                    break
                self._cond.wait(pause)  # stop() wakes this
            self._dirty_flag = False
            return Snapshot(self._config, dict(self._joints), self._stamp_ns, self._received,
                            self._position.copy(), self._orientation.copy(),
                            changed=self._changed_at)

    def _monitor_step(self, snap: Snapshot) -> None:
        cfg = snap.config
        if not snap.joints:
            return  # the latched "waiting for joint_states" verdict stands
        missing = [j for j in cfg.hand.joint_names if j not in snap.joints]
        if missing and cfg.require_all_joints:
            detail = (f"waiting for {len(missing)} of the hand's {len(cfg.hand.joint_names)} "
                      'joints on '
                      f'joint_states: {short_list(missing)}')
            if detail != self._last_unknown_detail:
                self._last_unknown_detail = detail
                self.outputs.unknown(detail, cfg, snap.stamp_ns)
            return
        joints = full_posture(cfg, snap.joints)
        last = self._last_inputs
        if (last is not None and last[0] == cfg.version
                and max_joint_change(joints, last[1]) <= cfg.joint_tolerance
                and pose_change(cfg.obj, last[2], last[3], snap.position, snap.orientation)
                <= cfg.pose_tolerance):
            return
        self._last_inputs = (cfg.version, joints, snap.position, snap.orientation)
        self._last_unknown_detail = None

        def cancel(_done, _total):
            if self._stopping.is_set() or self._config.version != cfg.version:
                raise Cancelled()

        quick = cfg.mode == 'certified' and 0 < cfg.quick_time_budget < cfg.time_budget
        if quick and self._cache.get(cache_key(cfg, joints, cfg.obj_key, snap.position,
                                               snap.orientation, cfg.grid, cfg.mode,
                                               cfg.time_budget)) is not None:
            quick = False  # the full answer is known: publish it alone
        result = self._answer_snapshot(snap, joints, cancel,
                                       cfg.quick_time_budget if quick else None)
        if not quick or result is None or result.verdict.name != 'UNCERTAIN':
            return
        if self._moved_since(cfg, joints, snap):
            # the hand moved on: its newest state comes first; should it come back to this
            # state, the refinement is still owed, so the state is not marked as done
            self._last_inputs = None
            return

        def cancel_refinement(_done, _total):
            cancel(_done, _total)
            if self._moved_since(cfg, joints, snap):  # a newer state matters more
                raise Cancelled()

        with self._cond:
            self._stats.refinements += 1
        self._answer_snapshot(snap, joints, cancel_refinement, None)

    def _moved_since(self, cfg: NodeConfig, joints: dict, snap: Snapshot) -> bool:
        """
        Tell whether a state that differs from ``snap`` arrived since.

        Has a state arrived since ``snap`` that differs from it by more than the tolerances (a hand
        holding still keeps publishing the same joint states)?
        """
        with self._cond:
            if not self._dirty_flag:
                return False
            current = full_posture(cfg, self._joints)
            position, orientation = self._position.copy(), self._orientation.copy()
        return (max_joint_change(current, joints) > cfg.joint_tolerance
                or pose_change(cfg.obj, snap.position, snap.orientation, position, orientation)
                > cfg.pose_tolerance)

    def _answer_snapshot(self, snap: Snapshot, joints: dict, cancel, time_budget):
        """
        Compute and hand out the verdict of ``snap`` (and its markers).

        The result, or ``None`` when the computation failed (an UNKNOWN verdict is handed out
        then).
        """
        cfg = snap.config
        try:
            result, geometry = self.evaluate(cfg, joints, cfg.obj, cfg.obj_key, snap.position,
                                             snap.orientation, cfg.grid, cfg.mode, cancel,
                                             time_budget=time_budget)
        except Cancelled:
            self._last_inputs = None
            raise
        except (CageError, ValueError, MemoryError) as exc:
            self._record_failure(str(exc), snap)
            return None
        latency = time.monotonic() - snap.changed
        with self._cond:  # the figures first: whoever sees the verdict sees them too
            s = self._stats
            changed = result.verdict.name != s.last_verdict
            s.verdict_changes += int(changed)
            s.computations += 1
            s.last_compute_time = float(result.compute_time)
            s.last_latency = latency
            s.last_verdict = result.verdict.name
            s.last_detail = result.detail
            s.last_failed = False
        self.outputs.verdict(result, cfg, snap.stamp_ns)
        if changed:  # one line per verdict change, not one per message
            self.log.info(
                f"verdict {result.verdict.name}{' (certified)' if result.certified else ''}: "
                f'{result.free_components} free components, {result.compute_time:.2f} s — '
                f'{result.detail}')
        if cfg.publish_markers:
            try:  # markers are a picture of the verdict: a failure here must not replace it
                self.outputs.markers(result, geometry, snap)
            except Exception as exc:
                self.count_marker_failure()
                self.internal_error('markers', exc)
        return result

    def _record_failure(self, reason: str, snap: Snapshot) -> None:
        if self._stopping.is_set():
            return
        with self._cond:
            s = self._stats
            s.computations_failed += 1
            s.last_error = reason
            s.last_error_time = time.monotonic()
            s.last_failed = True
            s.last_verdict = 'UNKNOWN'
        self.outputs.unknown(f'cannot compute: {reason}', snap.config, snap.stamp_ns)
        self.log.warning(f'monitor: {reason}', throttle_duration_sec=WARN_THROTTLE_S)

    def evaluate(self, cfg: NodeConfig, joints: dict, obj, obj_key, position, orientation,
                 grid: GridSpec, mode: str, progress, time_budget: float | None = None):
        """
        ``(CageResult, HandGeometry)`` of one query; identical inputs come from the cache.

        ``time_budget``: certified mode's budget (default the ``time_budget`` parameter).
        """
        budget = float(cfg.time_budget if time_budget is None else time_budget)
        key = cache_key(cfg, joints, obj_key, position, orientation, grid, mode, budget)
        hit = self._cache.get(key)
        if hit is not None:
            with self._cond:
                self._stats.cache_hits += 1
            return hit
        geometry = cfg.hand.geometry(joints)
        result = check_cage(geometry, obj, position, orientation, grid=grid, mode=mode,
                            progress=progress, memory_budget=cfg.memory_budget,
                            time_budget=budget)
        self._cache.put(key, (result, geometry))
        return result, geometry

    # ------------------------------------------------------------------ diagnostics

    def diagnostics(self, description_status: str = '') -> tuple[str, str, dict[str, str]]:
        """
        ``(level, message, values)`` of ``/diagnostics`` at this moment.

        Level ``'OK'``, ``'WARN'`` or ``'ERROR'``; ``description_status``: '' or why the last
        robot_description was refused (the node's).
        """
        cfg = self._config
        with self._cond:
            s = self._stats.copy()
            received = self._received
            n_missing = sum(1 for j in cfg.hand.joint_names if j not in self._joints)
        now = time.monotonic()
        if s.last_failed:
            level, message = 'ERROR', f'computation failed: {s.last_error}'
        elif received is None:
            level, message = 'WARN', 'no joint state received yet'
        elif n_missing and cfg.require_all_joints:
            level, message = 'WARN', f'waiting for {n_missing} joints'
        else:
            level, message = 'OK', f'verdict {s.last_verdict}'
        values = {
            'verdict': s.last_verdict,
            'state_age': '' if received is None else f'{now - received:.3f}',
            'compute_time': _fmt(s.last_compute_time),
            'verdict_latency': _fmt(s.last_latency),
            'last_error': s.last_error,
            'last_error_age': ''
            if s.last_error_time is None
            else f'{now - s.last_error_time:.1f}',
            'joints_missing': str(n_missing),
            'joint_states_accepted': str(s.joint_states_accepted),
            'joint_states_refused': str(s.joint_states_refused),
            'joint_states_late': str(s.joint_states_late),
            'joint_states_ignored': str(s.joint_states_ignored),
            'joint_states_clamped': str(s.joint_states_clamped),
            'joint_states_out_of_limits': str(s.joint_states_out_of_limits),
            'stamp_resets': str(s.stamp_resets),
            'stamps_in_future': str(s.stamps_in_future),
            'object_poses_accepted': str(s.object_poses_accepted),
            'object_poses_refused': str(s.object_poses_refused),
            'object': cfg.obj.source,
            'objects_accepted': str(s.objects_accepted),
            'objects_refused': str(s.objects_refused),
            'last_refusal': s.last_refusal,
            'computations': str(s.computations),
            'refinements': str(s.refinements),
            'computations_failed': str(s.computations_failed),
            'internal_errors': str(s.internal_errors),
            'cache_hits': str(s.cache_hits),
            'queries_answered': str(s.queries_answered),
            'queries_refused': str(s.queries_refused),
            'queries_in_flight': str(s.queries_in_flight),
            'grid': f'{cfg.grid.voxel_size:g} m x {cfg.grid.orientations} orientations, '
            f'{cfg.mode}',
            'hand': cfg.hand.name,
            'robot_description': description_status,
        }
        if description_status and level == 'OK':
            level, message = 'WARN', f'robot_description {description_status}'[:MAX_ERROR_CHARS]
        return level, message, values

    # ------------------------------------------------------------------ the service

    def answer(self, prepare: Callable[[NodeConfig], Request]) -> Answer:
        """
        Answer one ``~/check_cage`` request in this thread (computing in a daemon thread).

        ``prepare(config)`` converts the request (it may raise :class:`Refusal`, e.g. for a
        pose it cannot transform).  Every refusal — busy, invalid, the engine's, shutting
        down, an internal error — is an :class:`Answer` with ``success`` false and the reason.
        """
        cfg = self._config
        with self._cond:
            busy = self._stats.queries_in_flight >= cfg.max_queued_queries
            if not busy:
                self._stats.queries_in_flight += 1
        if busy:
            return self._refuse(cfg, f'busy: {cfg.max_queued_queries} queries are being '
                                     'answered or waiting; try again later')
        try:
            query = self.prepare_query(prepare(cfg), cfg)

            def cancel(_done, _total):
                if self._stopping.is_set():
                    raise Cancelled()

            def compute():
                return self.evaluate(cfg, query.joints, query.obj, query.obj_key, query.position,
                                     query.orientation, query.grid, query.mode, cancel)

            self._acquire_query_slot()
            try:
                result, _ = self._in_daemon_thread(compute)
            finally:
                self._query_slots.release()
            with self._cond:
                self._stats.queries_answered += 1
            return Answer(True, query.notes, cfg, result, query)
        except Refusal as exc:
            return self._refuse(cfg, str(exc))
        except (QueryError, HandError, ShapeError) as exc:
            return self._refuse(cfg, str(exc))
        except Cancelled:
            return self._refuse(cfg, 'the node is shutting down')
        except MemoryError:
            return self._refuse(cfg, 'out of memory while answering; use a coarser grid')
        except ValueError as exc:
            # the engine refusing a grid (e.g. fewer than 3 voxels in the box)
            return self._refuse(cfg, exc_text(exc, with_type=False))
        except BaseException as exc:  # a bug (SystemExit too) must not reach the executor
            text = self.internal_error('check_cage', exc)
            return self._refuse(cfg, f'internal error: {text}')
        finally:
            with self._cond:
                self._stats.queries_in_flight -= 1

    def _refuse(self, cfg: NodeConfig, message: str) -> Answer:
        with self._cond:
            self._stats.queries_refused += 1
        return Answer(False, message, cfg)

    def _acquire_query_slot(self) -> None:
        """Wait for one of the ``max_concurrent_queries`` slots; :class:`Cancelled` on stop."""
        while not self._query_slots.acquire(timeout=0.1):
            if self._stopping.is_set():
                raise Cancelled()
        if self._stopping.is_set():
            self._query_slots.release()
            raise Cancelled()

    def _in_daemon_thread(self, fn):
        """
        ``fn()`` computed in a daemon thread.

        This (executor) thread waits for it, but gives up with :class:`Cancelled` as soon as the
        monitor stops, so that neither the executor nor the interpreter's exit waits for a
        computation (``fn`` stops at its next progress step).
        """
        box: dict = {}

        def run():
            try:
                box['value'] = fn()
            except BaseException as exc:  # handed to the waiting thread
                box['error'] = exc
            finally:
                with self._cond:
                    box['done'] = True
                    self._cond.notify_all()

        threading.Thread(target=run, name='cage_query', daemon=True).start()
        with self._cond:
            self._cond.wait_for(lambda: 'done' in box or self._stopping.is_set())
        if 'done' not in box:
            raise Cancelled()
        if 'error' in box:
            raise box['error']
        return box['value']

    def prepare_query(self, req: Request, cfg: NodeConfig) -> Query:
        """
        Validate a request and resolve its defaults (the rules: :mod:`cage_ros.monitor.intake`).

        Raises :class:`Refusal`.
        """
        position, orientation = req.position, req.orientation
        hand = cfg.hand
        stamp, stamp_ns = None, 0
        if len(req.names) == 0:
            if len(req.positions):
                raise Refusal(f'joint_state has {len(req.positions)} positions but no names')
            with self._cond:
                latest = dict(self._joints)
                stamp_ns = self._stamp_ns
                received = self._received is not None
            if not received:
                raise Refusal('no joint state received yet on joint_states; send the posture to '
                              "test in joint_state (a what-if query) or wait for the hand's joint "
                              'states')
            given: dict = {}
        else:
            given = what_if_joints(req.names, req.positions, req.velocity, req.effort, hand.name,
                                   hand.joint_names, cfg.limits)
            with self._cond:
                latest = dict(self._joints)
            stamp = req.stamp
        merged = {**latest, **given}
        missing = [j for j in hand.joint_names if j not in merged]
        if missing and cfg.require_all_joints:
            raise Refusal(f"joint_state: {len(missing)} of the hand's joints are neither in the "
                          'request '
                          f'nor received on joint_states: {short_list(missing)} (send them, or '
                          'set '
                          'require_all_joints to false to use their URDF defaults)')
        joints = full_posture(cfg, merged)

        notes = ''
        if req.make_object is None:
            obj, obj_key = cfg.obj, cfg.obj_key
        else:
            obj, obj_key, notes = req.make_object()
        grid = request_grid(req.orientation_samples, req.voxel_size, cfg.grid, VOXEL_RANGE)
        mode = 'nominal' if req.nominal else 'certified'
        if req.mesh_vertices_without_triangles:
            notes = (f'object_mesh has {req.mesh_vertices_without_triangles} vertices but no '
                     'triangles: '
                     'ignored, object used')
        return Query(joints=joints, obj=obj, obj_key=obj_key, position=position,
                     orientation=orientation, grid=grid, mode=mode, stamp=stamp,
                     stamp_ns=stamp_ns, notes=notes)


def full_posture(cfg: NodeConfig, given: dict) -> dict:
    """Every joint of the hand: ``given``'s position, else its URDF default."""
    defaults = cfg.hand.default_positions()
    return {j: float(given.get(j, defaults[j])) for j in cfg.hand.joint_names}


def cache_key(cfg: NodeConfig, joints: dict, obj_key, position, orientation, grid: GridSpec,
              mode: str, budget: float) -> tuple:
    """Every input of one computation (the key of the result cache)."""
    return (cfg.hand, obj_key, tuple(joints[j] for j in cfg.hand.joint_names),
            tuple(np.round(position, 12)), tuple(np.round(orientation, 12)), grid, mode,
            int(cfg.memory_budget), float(budget))


def exc_text(exc: BaseException, with_type: bool = True) -> str:
    """``Type: message`` of an exception, cut to :data:`MAX_ERROR_CHARS`."""
    text = f'{type(exc).__name__}: {exc}' if with_type else str(exc)
    return text if len(text) <= MAX_ERROR_CHARS else text[:MAX_ERROR_CHARS] + '…'


def _fmt(x: float) -> str:
    return '' if x is None or not math.isfinite(x) else f'{x:.3f}'
