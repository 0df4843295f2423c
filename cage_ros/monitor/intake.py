"""
What the live monitor accepts, and why it refuses the rest: the one statement of the rules.

Plain functions over names, numbers and stamp-like objects (anything with ``sec`` and
``nanosec``); nothing here imports ROS.  :class:`cage_ros.monitor.core.CageMonitor` applies
them, the node (:mod:`cage_ros.ros.node`) only converts messages into their arguments.  The
README points here.

Units: metres, radians (metres for prismatic joints), seconds; quaternions (x, y, z, w).

Joint states (``joint_states``; :func:`joint_update`)
-----------------------------------------------------
* Names are first mapped onto the hand's (the ``joint_renames``, ``joint_renames_file``,
  ``joint_strip_prefix``, ``joint_add_prefix`` parameters, :mod:`cage_ros.model.joint_names`);
  a mapping that would make two names one refuses the message.
* The message must name at least one joint and at most :data:`MAX_JOINT_NAMES`; the names
  must be non-empty and distinct; ``position`` must be as long as ``name``, and
  ``velocity`` / ``effort`` empty or as long as ``name`` (as ``sensor_msgs/JointState``
  defines them) — otherwise the whole message is refused (:class:`IntakeError`).  The size
  limit is checked first, so a huge message costs no more than its deserialisation.
* Names the hand does not have are ignored (joint_states usually carry an arm's joints too);
  each such name is reported once.  A message with none of the hand's joints is ignored.
* A non-finite (NaN/inf) position of one of the hand's joints refuses the whole message:
  applying only part of it could produce a posture that never existed.
* A position outside the joint's URDF limits by at most its tolerance
  (``joint_limit_tolerance``, rad / ``prismatic_limit_tolerance``, m) is **clamped** into
  them and reported (``JointUpdate.clamped``; counted and warned): encoders overshoot limits
  by noise; the geometry is computed at the nearest posture the URDF allows.  A position
  further out (``1e300``, a unit mistake, a broken driver) is not a posture of this hand:
  the whole message is refused (:class:`OutOfLimitsError`), as for a non-finite one.
* ``header.stamp`` must be a valid time (``sec >= 0``, ``nanosec < 10**9``,
  :func:`check_stamp`).
* Accepted positions are merged by joint name into the monitor's state, so several
  publishers may each cover some of the hand's joints.  With ``require_all_joints`` the
  monitor computes only once every joint of the hand has been received.

Stamps (:func:`stamp_order`)
----------------------------
A zero stamp means "now" (the node's clock).  A stamp older than the newest one already
applied to the same joint, by at most :data:`STAMP_REORDER_WINDOW_NS` (1 s), is a late
(out-of-order) message: refused, the newer state is kept.  A step back of more than 1 s is a
clock reset — ``ros2 bag play --loop``, a simulation reset — accepted with a warning, so the
node never locks itself out.  Stamps are never compared with the node's clock to refuse
anything (bag replays and simulators stamp in their own time); one more than
:data:`STAMP_FUTURE_WARN_NS` (1 s) ahead of the node's clock is accepted with a warning
(clocks not synchronised, or ``use_sim_time`` not set like the publisher's).  Order is
tracked per joint, so several publishers with slightly different clocks may each cover
some joints.

Object poses (``~/object_pose`` and the service's ``object_pose``; :func:`pose_in_base`)
-----------------------------------------------------------------------------------------
The position must be 3 finite numbers and the quaternion of unit length (within 1e-3; it is
normalised).  ``header.frame_id`` empty or the hand's base frame is taken as it is; a pose in
another frame is transformed into the base frame by the node (tf2, at ``header.stamp``,
waiting up to ``transform_timeout``) — refused when it cannot be, or when tf2_ros is not
installed (:func:`pose_in_base`).

Service requests (``~/check_cage``; :func:`what_if_joints`, :func:`request_grid`)
----------------------------------------------------------------------------------
* No joint names: the hand's latest joint state is used (refused before any arrived);
  positions without names are refused.
* A what-if posture (names given) has the structure of a joint state (the rules above), only
  the hand's joint names, finite positions, and every position *within* the joint limits —
  it is refused, not clamped, outside them: a deliberate request, not a noisy sensor.  Joints
  it does not name come from the latest joint state; with ``require_all_joints`` a joint in
  neither refuses the request.
* ``orientation_samples`` 0 or one of the valid grid sizes; ``voxel_size`` 0 or within the
  ``voxel_size`` parameter's range (1e-5 to 1 m); 0 means the node's setting.  A grid over
  ``memory_budget`` is refused by the engine, saying how much it needs.
* A mesh with vertices but no triangles is ignored (the object is used), with a note.

Messages that quote the input (names, frames) are bounded: long lists are shortened
(:func:`short_list`) and long strings cut (:func:`shown`), so a hostile message cannot
produce a megabyte of log.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np

from ..engine import orientations
from ..engine.errors import CageError
from ..engine.objects import ObjectShape
from ..engine.query import normalize_quaternion
from ..engine.result import GridSpec, QueryError
from ..engine.rotations import rotation_angle

#: refuse joint_states messages with more names than this (a malformed or hostile message)
MAX_JOINT_NAMES = 10_000
#: a stamp older than the newest one already applied to the same joint by at most this much
#: (ns) is a late, out-of-order message and is refused; a larger step back is a clock reset
#: (a bag replayed in a loop, a simulation reset) and is accepted
STAMP_REORDER_WINDOW_NS = 1_000_000_000
#: a stamp further ahead of the node's clock than this (ns) is accepted with a warning
STAMP_FUTURE_WARN_NS = 1_000_000_000
#: longest string quoted in a refusal message (characters)
MAX_SHOWN_CHARS = 80


class IntakeError(CageError, ValueError):
    """A joint_states message that is refused as a whole; the message says why."""


class OutOfLimitsError(IntakeError):
    """A joint_states position further outside its joint's limits than the tolerance."""


def check_stamp(stamp, what: str = 'header.stamp') -> int:
    """
    Return a message stamp as integer nanoseconds; raises :class:`IntakeError` for an invalid time.

    ``builtin_interfaces/Time`` allows a negative ``sec`` and a ``nanosec`` of 10**9 or more;
    neither is a time ROS can represent (``rclpy.time.Time`` refuses both).
    """
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0 or nanosec >= 1_000_000_000:
        raise IntakeError(f'{what} (sec={sec}, nanosec={nanosec}) is not a valid time '
                          '(sec must be >= 0 and nanosec < 1000000000)')
    return sec * 1_000_000_000 + nanosec


def stamp_order(stamp_ns: int, newest_ns: int | None,
                window_ns: int = STAMP_REORDER_WINDOW_NS) -> str:
    """
    How a stamp relates to the newest stamp already applied to the same joints.

    ``'new'``: not older (equal stamps count as new: some publishers never update them);
    ``'late'``: older by at most ``window_ns`` — an out-of-order message, to be refused;
    ``'reset'``: older by more — a clock reset (bag loop, simulation reset), to be accepted.
    """
    if newest_ns is None or stamp_ns >= newest_ns:
        return 'new'
    return 'late' if newest_ns - stamp_ns <= window_ns else 'reset'


def shown(text, limit: int = MAX_SHOWN_CHARS) -> str:
    """``repr(text)``, cut to about ``limit`` characters (for messages that quote input)."""
    r = repr(text)
    return r if len(r) <= limit else r[:limit] + f"…' ({len(str(text))} characters)"


def short_list(items, limit: int = 6) -> str:
    """
    Return ``'a, b, c, … (40 in all)'``.

    At most ``limit`` items of ``items`` (strings as they are, each cut to
    :data:`MAX_SHOWN_CHARS`).
    """
    items = list(items)
    cut = [s if len(s) <= MAX_SHOWN_CHARS else s[:MAX_SHOWN_CHARS] + '…'
           for s in (str(i) for i in items[:limit])]
    return ', '.join(cut) + (f', … ({len(items)} in all)' if len(items) > limit else '')


@dataclass(frozen=True)
class JointUpdate:
    """
    What one joint_states message says about the hand.

    positions : the hand's joints named in the message → position (rad or m), clamped.
    ignored : names in the message that the hand does not have.
    clamped : hand joints whose position was outside the URDF limits by at most the
        tolerance (and was clamped).
    """

    positions: dict[str, float]
    ignored: tuple[str, ...] = ()
    clamped: tuple[str, ...] = ()


def check_joint_arrays(names: Sequence[str], positions: Sequence[float],
                       velocity: Sequence[float] = (), effort: Sequence[float] = (),
                       what: str = '') -> None:
    """
    Check the structure of a ``sensor_msgs/JointState``.

    Raises :class:`IntakeError` unless there are 1 to :data:`MAX_JOINT_NAMES` distinct, non-empty
    names, as many positions, and ``velocity`` / ``effort`` are empty or as long as ``name``. Costs
    O(len(names)).
    """
    pre = f'{what}: ' if what else ''
    n_names, n_pos = len(names), len(positions)
    if n_names > MAX_JOINT_NAMES:
        raise IntakeError(f'{pre}{n_names} joint names (more than {MAX_JOINT_NAMES})')
    if n_names == 0:
        raise IntakeError(f'{pre}no joint names ({n_pos} positions); nothing to apply')
    if n_names != n_pos:
        raise IntakeError(f'{pre}{n_names} joint names but {n_pos} positions')
    for field_name, arr in (('velocity', velocity), ('effort', effort)):
        if len(arr) not in (0, n_names):
            raise IntakeError(f'{pre}{n_names} joint names but {len(arr)} {field_name} values '
                              f'({field_name} must be empty or one per name)')
    seen: set[str] = set()
    dups: set[str] = set()
    for n in names:
        if n in seen:
            dups.add(n)
        seen.add(n)
    if dups:
        raise IntakeError(f'{pre}duplicate joint name(s) {short_list(sorted(map(repr, dups)))}')
    if '' in seen:
        raise IntakeError(f"{pre}joint name #{list(names).index('')} is empty")


def joint_update(names: Sequence[str], positions: Sequence[float],
                 limits: Mapping[str, tuple[float, float]],
                 velocity: Sequence[float] = (), effort: Sequence[float] = (),
                 tolerance: Mapping[str, float] | None = None) -> JointUpdate:
    """
    Return the hand's part of a ``sensor_msgs/JointState``.

    (see the module docstring for the rules).

    Parameters
    ----------
    names, positions
        the message's ``name`` and ``position`` arrays.
    limits
        the hand's actuated joints → ``(lower, upper)`` (``Hand.limits()``).
    velocity, effort
        the message's ``velocity`` and ``effort`` arrays (only their lengths
        are checked; their values are not used).
    tolerance
        joint → how far (rad or m, >= 0) outside its limits a position is still
        clamped; further out refuses the message.  ``None`` (or a joint not in it):
        every finite position is clamped.

    Raises
    ------
    IntakeError : see :func:`check_joint_arrays`; a non-finite position of one of the hand's
        joints; :class:`OutOfLimitsError` for a position beyond its limits by more than its
        tolerance.  The message ends with "message dropped".

    """
    try:
        check_joint_arrays(names, positions, velocity, effort)
    except IntakeError as exc:
        raise IntakeError(f'{exc}; message dropped') from None
    accepted: dict[str, float] = {}
    ignored: list[str] = []
    clamped: list[str] = []
    bad: list[str] = []
    far: list[str] = []
    tolerance = tolerance or {}
    for name, value in zip(names, positions):
        bounds = limits.get(name)
        if bounds is None:
            ignored.append(name)
            continue
        x = float(value)
        if not math.isfinite(x):
            bad.append(f'{name}={x}')
            continue
        lo, hi = bounds
        if x < lo or x > hi:
            tol = tolerance.get(name, math.inf)
            if x < lo - tol or x > hi + tol:
                far.append(f'{name}={x:g} not in [{lo:g}, {hi:g}] ± {tol:g}')
                continue
            clamped.append(name)
            x = min(max(x, lo), hi)
        accepted[name] = x
    if bad:
        raise IntakeError(f'non-finite position(s) {short_list(bad)}; message dropped')
    if far:
        raise OutOfLimitsError('position(s) far outside the URDF limits (more than the '
                               'tolerance, '
                               f'rad or m): {short_list(far)}; not a posture of this hand, '
                               'message '
                               'dropped')
    return JointUpdate(accepted, tuple(ignored), tuple(clamped))


def prismatic_joints(urdf_xml: str, joint_names: Sequence[str]) -> frozenset[str]:
    """
    Return the names among ``joint_names`` of the URDF's prismatic joints.

    Return the names among ``joint_names`` of the URDF's prismatic joints (their positions are
    metres, the others' radians), from the URDF text a :class:`cage_ros.model.hand.Hand` was
    loaded from (``Hand.urdf_xml``: already checked, no DTD or entities).  Empty when the
    text cannot be read.
    """
    import xml.etree.ElementTree as ET

    wanted = set(joint_names)
    try:
        root = ET.fromstring(urdf_xml)
    except (ET.ParseError, TypeError, ValueError):
        return frozenset()
    return frozenset(j.get('name') for j in root.iter('joint')
                     if j.get('type') == 'prismatic' and j.get('name') in wanted)


def max_joint_change(a: Mapping[str, float], b: Mapping[str, float]) -> float:
    """
    Largest ``|a[j] - b[j]|`` over the joints of either mapping.

    (``inf`` if one lacks a joint).
    """
    if a.keys() != b.keys():
        return math.inf
    return max((abs(a[k] - b[k]) for k in a), default=0.0)


def pose_change(obj: ObjectShape, p0, q0, p1, q1) -> float:
    """
    Bound (m) on how far any point of ``obj`` moves between two poses.

    ``|Δposition| + circumradius · Δangle``
    (:func:`cage_ros.engine.rotations.rotation_angle` between the quaternions).
    """
    dp = float(np.linalg.norm(np.asarray(p1, float) - np.asarray(p0, float)))
    return dp + obj.circumradius * float(rotation_angle(q0, q1))


class Refusal(Exception):
    """A service request (or an object pose) that is refused; ``str()`` is the message."""


class Stamp(NamedTuple):
    """A ``builtin_interfaces/Time`` without ROS (what :func:`check_stamp` reads)."""

    sec: int = 0
    nanosec: int = 0


def check_pose(position, orientation, what: str) -> tuple[np.ndarray, np.ndarray]:
    """
    ``(position (3,), unit quaternion (4,))`` of a pose.

    Raises :class:`Refusal` unless the position is finite and the quaternion of unit length (within
    1e-3; normalised here).
    """
    position = np.asarray(position, dtype=float)
    if not np.all(np.isfinite(position)):
        raise Refusal(f'{what}: position must be 3 finite numbers (m), got {position.tolist()}')
    try:
        orientation = normalize_quaternion(orientation, f'{what}: orientation')
    except QueryError as exc:
        raise Refusal(str(exc)) from None
    return position, orientation


def pose_in_base(frame: str, position, orientation, base_frame: str, what: str,
                 transform: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Return a pose given in ``frame`` in ``base_frame``; raises :class:`Refusal`.

    Return a pose given in ``frame`` as ``(position (3,), unit quaternion (4,))`` in ``base_frame``
    (see the module docstring); raises :class:`Refusal`.

    ``transform(position, orientation)``: the pose in the base frame (the node's tf2 lookup;
    it raises :class:`Refusal`), or ``None`` when there is none — a pose in another frame is
    then refused.
    """
    if frame not in ('', base_frame) and transform is None:
        raise Refusal(f'{what}: header.frame_id is {shown(frame)}, but poses must be in the '
                      "hand's "
                      f'base frame {base_frame!r} (or empty): tf2_ros is not installed, so the '
                      'node cannot transform them; transform the pose first')
    position, orientation = check_pose(position, orientation, what)
    if frame not in ('', base_frame):
        position, orientation = transform(position, orientation)
    return position, orientation


def what_if_joints(names: Sequence[str], positions: Sequence[float], velocity: Sequence[float],
                   effort: Sequence[float], hand_name: str, joint_names: Sequence[str],
                   limits: Mapping[str, tuple[float, float]]) -> dict[str, float]:
    """
    Return the posture of a what-if request (see the module docstring).

    Raises :class:`Refusal`.
    """
    if len(names) != len(positions):
        raise Refusal(f'joint_state has {len(names)} names but {len(positions)} positions')
    try:
        check_joint_arrays(names, positions, velocity, effort, what='joint_state')
    except IntakeError as exc:
        raise Refusal(str(exc)) from None
    names, values = list(names), [float(v) for v in positions]
    known = set(joint_names)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise Refusal(f'joint_state: unknown joint name(s) {short_list(map(repr, unknown))}; hand '
                      f'{hand_name!r} has {len(known)} joints: {short_list(joint_names)}')
    bad = [f'{n}={v}' for n, v in zip(names, values) if not math.isfinite(v)]
    if bad:
        raise Refusal(f'joint_state: positions must be finite numbers: {short_list(bad)}')
    out = [f'{n}={v:g} not in [{limits[n][0]:g}, {limits[n][1]:g}]'
           for n, v in zip(names, values) if not limits[n][0] <= v <= limits[n][1]]
    if out:
        raise Refusal(f'joint_state: outside the joint limits (rad or m): {short_list(out)}')
    return dict(zip(names, values))


def request_grid(orientation_samples: int, voxel_size: float, default: GridSpec,
                 voxel_range: tuple[float, float]) -> GridSpec:
    """
    Return the grid of a service request.

    0 means ``default``'s value; raises :class:`Refusal`.
    """
    n = int(orientation_samples) or default.orientations
    if n not in orientations.VALID_SIZES:
        raise Refusal("orientation_samples must be 0 (the node's default, "
                      f'{default.orientations}) '
                      f"or one of {', '.join(map(str, orientations.VALID_SIZES))}; got {n}")
    voxel = float(voxel_size)
    lo, hi = voxel_range
    if not (voxel == 0 or lo <= voxel <= hi):
        raise Refusal(f"voxel_size must be 0 (the node's default, {default.voxel_size:g} m) or a "
                      f'finite size from {lo:g} to {hi:g} in metres; got {voxel}')
    return GridSpec(voxel_size=voxel or default.voxel_size, box_size=default.box_size,
                    orientations=n)
