"""``cage_node``: the live caging monitor and the ``~/check_cage`` service.

A thin ROS shell over the engine (:mod:`cage_ros.engine.query`): messages are converted at the
edges (:mod:`cage_ros.ros.ros_convert`), the computation runs outside the executor.

Threads
-------
* The executor (a ``MultiThreadedExecutor``) runs the intake (``joint_states``, the
  diagnostics timer) in one mutually exclusive callback group and the service in a
  reentrant group, so a long query never delays the intake.  ``~/object_pose`` has a group
  of its own (a pose in another frame may wait for tf2); ``~/object`` and ``~/object_mesh``
  run in the node's default group with the parameter services, so an object from a topic
  and a parameter change never build a configuration at the same time.
* One **monitor worker** thread keeps the verdict current.  The intake only merges the
  newest joint positions into the state and wakes the worker; the worker takes a snapshot
  of the *newest* state whenever it is free, so there is never a queue of stale work.
  Motions below ``joint_tolerance`` / ``pose_tolerance`` cause no recomputation.
* Service calls compute in the executor thread that took them; at most
  ``max_concurrent_queries`` run at once and at most ``max_queued_queries`` are accepted
  (running or waiting) — more are refused at once as busy.  The executor has enough
  threads for that many calls plus the intake.

Failure policy
--------------
No input can crash the node or corrupt its state.  Every entry point validates and refuses
with a reason (a throttled warning and a counter on ``/diagnostics`` for topics,
``success=false`` + ``message`` for the service, ``SetParametersResult.reason`` for
parameters), keeping the previous good state.  Messages that quote the input are bounded
(long lists shortened, long strings cut).

* **joint_states** (:func:`cage_ros.ros.ros_convert.joint_update`): refused as a whole —
  mismatched ``name`` / ``position`` lengths, ``velocity`` or ``effort`` neither empty nor
  one per name, no names, an empty or duplicate name, more than 10 000 names (checked
  first: a huge message costs only its deserialisation), a NaN/inf position of one of the
  hand's joints, an invalid stamp (``sec < 0`` or ``nanosec >= 10**9``), a position further
  outside the URDF limits than ``joint_limit_tolerance`` (rad) / ``prismatic_limit_tolerance``
  (m) — garbage such as 1e300 is not a posture.  Joints the hand does not have are ignored.
  A position outside the limits by at most the tolerance is **clamped** (encoders
  overshoot; counted and warned).
* **Stamps** (``header.stamp``; zero means "now", the node's clock).  A stamp older than
  the newest one already applied to the same joint, by at most 1 s, is a late
  (out-of-order) message: refused, the newer state is kept.  A step back of more than
  1 s is a clock reset — ``ros2 bag play --loop``, a simulation reset — accepted with a
  warning, so the node never locks itself out.  Stamps are never compared with the node's
  clock to refuse anything (bag replays and simulators stamp in their own time); one more
  than 1 s ahead of the node's clock is accepted with a warning (clocks not synchronised,
  or ``use_sim_time`` not set like the publisher's).  Order is tracked per joint, so
  several publishers with slightly different clocks may each cover some joints.
* **~/check_cage**: see :meth:`CageNode._prepare_query` and the README (every refusal says
  what and why; a what-if posture outside the joint limits is *refused*, not clamped: it is
  a deliberate request, not a noisy sensor).  ``voxel_size`` must be 0 or within the
  parameter's range (1e-5 to 1 m); a grid over ``memory_budget`` is refused saying how much
  it needs.
* **Faults**: a computation that raises — a refusal of the engine (``QueryError`` …) or
  any unexpected exception from a bug — publishes an ``UNKNOWN`` verdict with the reason
  and is reported on ``/diagnostics`` (ERROR); the worker thread survives, forgets the
  failed inputs and computes the next state (at most one retry per
  :data:`ERROR_RETRY_S`), even if it is unchanged.  Every ROS callback catches what it
  does not expect, so no exception reaches the executor.  A service client that goes away
  before its answer costs nothing but the computation.
* **Shutdown**: SIGINT/SIGTERM (or ``rclpy.shutdown``) end the process within a second,
  even mid-computation: computations run outside the executor's threads, in daemon threads
  that are abandoned (they stop at their next progress step); waiting service calls are
  answered "the node is shutting down"; :func:`main` destroys the ROS context (the DDS
  participant leaves the graph), gives the engine's worker processes
  :data:`WORKER_GRACE_S` to finish their chunk, then terminates them, freezes the garbage
  collector (the interpreter's exit would otherwise spend most of a second collecting the
  engine's caches), and a last-resort watchdog ends the process if the interpreter's own
  exit hangs (:func:`_exit_watchdog`).
"""

from __future__ import annotations

import gc
import math
import multiprocessing
import os
import sys
import threading
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.time import Time as RosTime
from sensor_msgs.msg import JointState
from shape_msgs.msg import Mesh, SolidPrimitive
from std_msgs.msg import String, UInt32
from visualization_msgs.msg import MarkerArray

from cage_ros_interfaces.msg import CageVerdict
from cage_ros_interfaces.srv import CheckCage

from ..engine import objects, orientations, parallel
from ..engine.objects import ShapeError
from ..engine.query import check_cage, format_bytes, normalize_quaternion, plan_query
from ..engine.result import DEFAULT_MEMORY_BUDGET, DEFAULT_MODE, MODES, GridSpec, QueryError
from ..model import description, joint_names
from ..model.hand import Hand, HandError
from .ros_convert import (MAX_JOINT_NAMES, STAMP_FUTURE_WARN_NS, IntakeError, OutOfLimitsError,
                          apply_transform, build_markers, check_joint_arrays, check_stamp,
                          joint_update, max_joint_change, mesh_from_msg, mesh_notes, ns_to_stamp,
                          object_from_msg, pose_change, pose_to_arrays, prismatic_joints,
                          short_list, shown, stamp_order, transform_to_arrays, unknown_verdict,
                          verdict_to_msg)

try:  # a full ROS install has tf2_ros; the PyPI wheels do not (poses must then be in the base frame)
    import tf2_ros
except ImportError:
    tf2_ros = None

NODE_NAME = "cage_node"

#: joint_states: the sensor-data profile (best effort, keep last 5) accepts both reliable
#: publishers (joint_state_broadcaster, joint_state_publisher) and best-effort ones.
JOINT_STATES_QOS = qos_profile_sensor_data
#: ~/object_pose: a stream of poses (a tracker); best effort accepts both kinds of publisher.
OBJECT_POSE_QOS = qos_profile_sensor_data
#: ~/object, ~/object_mesh: the object is a state, not a stream (like robot_description):
#: reliable (a mesh is one large message, none may be lost) and transient local, so that the
#: node gets the object a perception node published before the node started or restarted.
#: Publishers must offer reliable + transient local: a volatile publisher is incompatible
#: (rclpy warns "offering incompatible QoS" and no message arrives).
OBJECT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: ~/verdict, ~/free_components, ~/markers: latest state — a late subscriber gets it at once.
LATEST_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /diagnostics: as diagnostic_updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

OBJECT_TYPES = ("box", "sphere", "cylinder", "cone", "mesh")
#: seconds between repeats of the same throttled warning
WARN_THROTTLE_S = 5.0
#: most results kept for reuse (identical inputs are answered from here)
RESULT_CACHE_SIZE = 16
#: after an unexpected error in the monitor, wait at least this long (s) before computing again
ERROR_RETRY_S = 0.5
#: destroy_node() waits at most this long (s) for the monitor worker (a daemon) to stop
STOP_JOIN_S = 2.0
#: longest exception text quoted in a verdict or refusal (characters)
MAX_ERROR_CHARS = 300


# =============================================================================== parameters


#: GIL switch interval of the node's process (s; Python's default is 0.005)
GIL_SWITCH_INTERVAL = 0.0005
#: default time budget of one certified answer in the node (s); `cage-ros check` uses
#: engine.result.DEFAULT_TIME_BUDGET, the node must keep up with a moving hand
MONITOR_TIME_BUDGET = 2.0
#: default time budget of the monitor's first answer for a new state (s): a hand that moves
#: needs a quick answer more than a late proof (an UNCERTAIN one is refined if the state holds)
MONITOR_QUICK_BUDGET = 0.15


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, type, description and range (the README lists them)."""

    name: str
    default: object
    type: int
    description: str
    unit: str = ""
    read_only: bool = False
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    constraints: str = ""

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=self.type, read_only=self.read_only,
                                description=self.description + (f" [{self.unit}]" if self.unit else ""),
                                additional_constraints=self.constraints)
        if self.float_range is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(self.float_range[0]),
                                                         to_value=float(self.float_range[1]), step=0.0)]
        if self.int_range is not None:
            d.integer_range = [IntegerRange(from_value=int(self.int_range[0]),
                                            to_value=int(self.int_range[1]), step=1)]
        return d


_S, _D, _I, _B = (ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_DOUBLE,
                  ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_BOOL)
_DA = ParameterType.PARAMETER_DOUBLE_ARRAY

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("hand", "paper", _S,
              "The hand: 'paper' (the built-in eight-finger hand), a URDF file path, or the URDF "
              "XML text itself (as published on robot_description)."),
    ParamSpec("robot_description", "", _S,
              "The hand as URDF XML text (what robot_state_publisher publishes); when not empty it is "
              "used instead of hand. With subscribe_robot_description, each description received on "
              "the robot_description topic is set here (a bad one is refused, the old hand kept)."),
    ParamSpec("subscribe_robot_description", False, _B,
              "Take the hand from the robot_description topic (std_msgs/String, reliable, transient "
              "local, as robot_state_publisher publishes it); until one arrives, robot_description or "
              "hand is used.", read_only=True),
    ParamSpec("packages", "", _S,
              "Folders of ROS packages for package://NAME/ meshes and $(find NAME): NAME=DIR items "
              "separated by spaces or commas; they come before the ament index (AMENT_PREFIX_PATH) and "
              "ROS_PACKAGE_PATH.", constraints="NAME=DIR items"),
    ParamSpec("xacro_args", "", _S,
              "Arguments of a xacro hand file (.xacro, .urdf.xacro): name:=value items separated by "
              "spaces.", constraints="name:=value items"),
    ParamSpec("base_frame", "", _S,
              "Frame of the hand's geometry, verdicts and markers, and the only frame accepted for "
              "object poses; empty: the URDF's root link."),
    ParamSpec("object_type", "box", _S,
              "The monitored object: box, sphere, cylinder, cone (shape_msgs/SolidPrimitive) or mesh.",
              constraints="one of: " + ", ".join(OBJECT_TYPES)),
    ParamSpec("object_dimensions", [0.02, 0.02, 0.02], _DA,
              "SolidPrimitive dimensions: box [x, y, z], sphere [radius], cylinder and cone "
              "[height, radius].", unit="m"),
    ParamSpec("object_mesh", "", _S,
              "Mesh file (STL, OBJ, PLY) of the object, used when object_type is mesh."),
    ParamSpec("object_mesh_scale", 1.0, _D,
              "Factor from the mesh file's units to metres (0.001 for millimetres).",
              float_range=(1e-6, 1000.0)),
    ParamSpec("object_position", [0.0, 0.0, 0.015], _DA,
              "Initial position of the monitored object's reference point in base_frame; "
              "~/object_pose moves it.", unit="m"),
    ParamSpec("object_orientation", [0.0, 0.0, 0.0, 1.0], _DA,
              "Initial orientation of the monitored object: a unit quaternion (x, y, z, w)."),
    ParamSpec("transform_timeout", 0.1, _D,
              "How long to wait for the tf2 transform of a pose given in another frame than "
              "base_frame (only with tf2_ros; without it such poses are refused).", unit="s",
              float_range=(0.0, 10.0)),
    ParamSpec("voxel_size", 0.001, _D, "Edge of the position voxels.", unit="m",
              float_range=(1e-5, 1.0)),
    ParamSpec("box_size", 0.1, _D,
              "Edge of the cubic position box centred on the hand; 0: the smallest sound box "
              "(the hand's bounds grown by the object's circumradius).", unit="m",
              float_range=(0.0, 10.0)),
    ParamSpec("orientation_samples", 576, _I,
              "Number of orientation samples (unit quaternions, q and -q counted once).",
              constraints="one of: " + ", ".join(str(n) for n in orientations.VALID_SIZES)),
    ParamSpec("mode", DEFAULT_MODE, _S,
              "The monitor's test: nominal (the paper's method, not certified) or certified.",
              constraints="one of: " + ", ".join(MODES)),
    ParamSpec("joint_tolerance", 0.001, _D,
              "Recompute only when some joint moved more than this since the last computation.",
              unit="rad (m for prismatic joints)", float_range=(0.0, 10.0)),
    ParamSpec("pose_tolerance", 0.0001, _D,
              "Recompute only when some point of the object moved more than this since the last "
              "computation.", unit="m", float_range=(0.0, 10.0)),
    ParamSpec("joint_renames", "", _S,
              "Rename table for the names on joint_states, applied before the state reaches the "
              "monitor: FROM:=TO items separated by spaces or commas (q0:=finger0_joint1 "
              "q1:=finger0_joint2); they override joint_renames_file's entries.",
              constraints="FROM:=TO items; two names may not rename to the same joint"),
    ParamSpec("joint_renames_file", "", _S,
              "YAML file of renames for the names on joint_states, one 'recorded_name: "
              "hand_joint_name' per line; empty: none."),
    ParamSpec("joint_strip_prefix", "", _S,
              "Names on joint_states that start with this prefix lose it (then get "
              "joint_add_prefix); names in the rename table are left alone."),
    ParamSpec("joint_add_prefix", "", _S,
              "Prefix put before the names on joint_states (those that had joint_strip_prefix, "
              "or all of them when it is empty); names in the rename table are left alone."),
    ParamSpec("require_all_joints", True, _B,
              "Compute only once every joint of the hand has been received on joint_states; "
              "false: joints not received yet take their URDF defaults."),
    ParamSpec("joint_limit_tolerance", 0.05, _D,
              "joint_states: a revolute joint's position at most this far outside its URDF limits "
              "is clamped into them (encoder noise); further out, the whole message is refused.",
              unit="rad", float_range=(0.0, 100.0)),
    ParamSpec("prismatic_limit_tolerance", 0.005, _D,
              "joint_states: as joint_limit_tolerance, for prismatic joints.", unit="m",
              float_range=(0.0, 10.0)),
    ParamSpec("memory_budget", DEFAULT_MEMORY_BUDGET, _I,
              "Most memory one computation may need; larger grids are refused, saying how much "
              "they need.", unit="bytes", int_range=(1 << 20, 1 << 40)),
    ParamSpec("time_budget", MONITOR_TIME_BUDGET, _D,
              "Certified mode: the most time one answer may take (service calls, and the monitor's "
              "refinement of an UNCERTAIN quick answer); refinement stops there and the answer is "
              "UNCERTAIN if nothing was proved.", unit="s", float_range=(0.1, 3600.0)),
    ParamSpec("quick_time_budget", MONITOR_QUICK_BUDGET, _D,
              "Certified mode: time budget of the monitor's first answer for a new state; when that "
              "answer is UNCERTAIN and no newer state has arrived, the monitor computes again with "
              "time_budget and publishes the refined verdict (same stamp). 0 (or >= time_budget): "
              "one answer per state, with time_budget.", unit="s", float_range=(0.0, 3600.0)),
    ParamSpec("publish_markers", True, _B, "Publish ~/markers (visualization_msgs/MarkerArray) for RViz."),
    ParamSpec("max_marker_voxels", 20000, _I,
              "Most voxels of the caged region drawn in ~/markers (evenly subsampled beyond).",
              int_range=(0, 1_000_000)),
    ParamSpec("diagnostics_period", 1.0, _D, "Period of /diagnostics.", unit="s",
              read_only=True, float_range=(0.05, 60.0)),
    ParamSpec("max_concurrent_queries", 2, _I, "~/check_cage computations that run at once.",
              read_only=True, int_range=(1, 16)),
    ParamSpec("max_queued_queries", 8, _I,
              "~/check_cage calls accepted at once (running or waiting); more are refused as busy.",
              read_only=True, int_range=(1, 64)),
)
PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)
#: the parameters that define the monitored object (an object taken from ~/object or
#: ~/object_mesh stays until one of them changes)
OBJECT_PARAMETERS = ("object_type", "object_dimensions", "object_mesh", "object_mesh_scale")
#: the parameters that define the hand (cage_ros.model.description.hand_from_parameters, in order)
HAND_PARAMETERS = ("hand", "robot_description", "packages", "xacro_args")
#: robot_description: as robot_state_publisher publishes it (reliable, transient local, depth 1)
ROBOT_DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)


class ConfigError(ValueError):
    """A parameter set that cannot be used; the message names the parameter."""


@dataclass(frozen=True)
class NodeConfig:
    """Everything the node computes with, built from the parameters (and immutable)."""

    values: dict
    hand: Hand
    base_frame: str
    obj: objects.ObjectShape
    obj_key: tuple
    position: np.ndarray
    orientation: np.ndarray
    grid: GridSpec
    mode: str
    limits: dict  # the hand's joint limits, (lower, upper) by joint name
    #: joint_states: how far (rad or m) outside its limits each joint is still clamped
    limit_tolerance: dict | None = None
    version: int = 0
    names: joint_names.JointNameMap = joint_names.IDENTITY  # joint_states names -> the hand's

    def __getattr__(self, name):  # parameter values by name: cfg.joint_tolerance …
        values = object.__getattribute__(self, "values")
        if name in values:
            return values[name]
        raise AttributeError(name)


def _finite_list(values, count: int, name: str, unit: str) -> np.ndarray:
    arr = np.asarray(list(values), dtype=float)
    if arr.shape != (count,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be {count} finite numbers ({unit}), got {list(values)}")
    return arr


def build_config(values: dict, previous: NodeConfig | None = None,
                 object_override: tuple | None = None) -> NodeConfig:
    """A :class:`NodeConfig` from parameter values; reuses the hand and object of ``previous``.

    ``object_override``: ``(ObjectShape, key)`` of an object from a topic, used instead of the
    object parameters (the grid must still fit the memory budget with it).  An object from a
    topic in ``previous`` is kept while the object parameters are unchanged.

    Raises
    ------
    ConfigError : naming the parameter and saying why (nothing is changed).
    """
    v = dict(values)
    if previous is not None and all(previous.values[k] == v[k] for k in HAND_PARAMETERS):
        hand = previous.hand
    else:
        try:
            hand = description.hand_from_parameters(*(str(v[k]) for k in HAND_PARAMETERS))
        except (HandError, OSError, ValueError) as exc:  # the message names the parameter
            raise ConfigError(str(exc)) from None
    if not hand.joint_names:
        raise ConfigError(f"hand: {hand.name!r} has no actuated joints to monitor")
    base_frame = str(v["base_frame"]).strip() or hand.base_frame
    if any(c.isspace() or not c.isprintable() for c in base_frame):
        raise ConfigError(f"base_frame must not contain white space or control characters, "
                          f"got {shown(base_frame)}")

    kind = str(v["object_type"]).strip()
    if kind not in OBJECT_TYPES:
        raise ConfigError(f"object_type must be one of {', '.join(OBJECT_TYPES)}, got {kind!r}")
    if (object_override is None and previous is not None and previous.obj_key[0] == "topic"
            and all(previous.values[k] == v[k] for k in OBJECT_PARAMETERS)):
        object_override = (previous.obj, previous.obj_key)
    if object_override is not None:
        obj, key = object_override
    elif kind == "mesh":
        path = str(v["object_mesh"])
        if not path:
            raise ConfigError("object_type is mesh but object_mesh (the file) is empty")
        try:
            mtime = _mtime(path)
            key = ("mesh", path, float(v["object_mesh_scale"]), mtime)
            obj = (previous.obj if previous is not None and previous.obj_key == key
                   else objects.mesh(path, float(v["object_mesh_scale"])))
        except (ShapeError, OSError, ValueError) as exc:
            raise ConfigError(f"object_mesh: {exc}") from None
    else:
        dims = tuple(float(d) for d in v["object_dimensions"])
        key = ("primitive", kind, dims)
        try:
            obj = objects.from_name(kind, dims)
        except ShapeError as exc:
            raise ConfigError(f"object_dimensions: {exc}") from None

    position = _finite_list(v["object_position"], 3, "object_position", "m")
    try:
        orientation = normalize_quaternion(
            _finite_list(v["object_orientation"], 4, "object_orientation", "x, y, z, w"),
            "object_orientation")
    except QueryError as exc:
        raise ConfigError(str(exc)) from None

    n = int(v["orientation_samples"])
    if n not in orientations.VALID_SIZES:
        raise ConfigError(f"orientation_samples must be one of "
                          f"{', '.join(map(str, orientations.VALID_SIZES))}, got {n}")
    box = float(v["box_size"])
    grid = GridSpec(voxel_size=float(v["voxel_size"]), box_size=box if box > 0 else None,
                    orientations=n)
    try:
        grid.validate()
    except QueryError as exc:
        raise ConfigError(str(exc)) from None
    mode = str(v["mode"]).strip()
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    try:
        names = joint_names.build_map(joint_names.split_items(v["joint_renames"]),
                                      v["joint_renames_file"] or None, v["joint_strip_prefix"],
                                      v["joint_add_prefix"])
    except joint_names.JointNameError as exc:
        raise ConfigError(f"joint_renames/joint_renames_file/joint_strip_prefix/joint_add_prefix: "
                          f"{exc}") from None

    # The grid must fit the memory budget, estimated as the engine does for a query at the
    # URDF's default posture (the position box cropped to where the hand can matter, the
    # orientations reduced by the object's symmetry).
    try:
        plan = plan_query(hand.geometry(), obj, position, grid)
    except (ValueError, MemoryError) as exc:
        raise ConfigError(f"voxel_size/box_size/initial pose: cannot build the position grid: {exc}") from None
    budget = int(v["memory_budget"])
    if plan.memory > budget:
        shape = "x".join(str(k) for k in plan.region.shape)
        raise ConfigError(
            f"voxel_size {grid.voxel_size:g} m with {n} orientations needs about "
            f"{format_bytes(plan.memory)} ({shape} voxels x {len(plan.reduced.quaternions)} "
            f"orientations), more than memory_budget {format_bytes(budget)}")
    return NodeConfig(values=v, hand=hand, base_frame=base_frame, obj=obj, obj_key=key,
                      position=position, orientation=orientation, grid=grid, mode=mode,
                      limits=hand.limits(), limit_tolerance=_limit_tolerance(hand, v),
                      version=0 if previous is None else previous.version + 1, names=names)


def _limit_tolerance(hand: Hand, values: dict) -> dict:
    """Joint → how far (rad, or m for prismatic joints) outside its limits a joint_states
    position is still clamped (the two tolerance parameters)."""
    prismatic = prismatic_joints(hand.urdf_xml, hand.joint_names)
    rad, metres = float(values["joint_limit_tolerance"]), float(values["prismatic_limit_tolerance"])
    return {j: metres if j in prismatic else rad for j in hand.joint_names}


def _mtime(path: str) -> float:
    return os.stat(path).st_mtime


# =============================================================================== node state


class _Cancelled(BaseException):
    """Raised from the engine's progress callback to abandon a computation.

    A ``BaseException`` (like ``KeyboardInterrupt``) so that the engine's own
    ``except Exception`` fallbacks do not swallow it and carry on.
    """


class _Refusal(Exception):
    """A service request that is refused; ``str()`` is the message for the client."""


@dataclass
class _Snapshot:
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
class _Stats:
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
    last_refusal: str = ""  # why the last joint state, object pose or object was refused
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
    last_verdict: str = "UNKNOWN"
    last_detail: str = ""
    last_error: str = ""
    last_error_time: float | None = None
    last_failed: bool = False
    verdict_changes: int = 0  # computed verdicts that differ from the one before (each logged once)

    def copy(self) -> "_Stats":
        return _Stats(**self.__dict__)


class _ResultCache:
    """A small LRU of results keyed by every input of a computation (thread-safe)."""

    def __init__(self, size: int = RESULT_CACHE_SIZE):
        self._size = size
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
            return hit

    def put(self, key, value) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self._size:
                self._items.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


# =============================================================================== the node


class CageNode(Node):
    """The live caging monitor (see the module docstring)."""

    def __init__(self, node_name: str = NODE_NAME, tf_buffer=None, **kwargs):
        """``tf_buffer``: what transforms poses in other frames — anything with tf2_ros
        ``Buffer.lookup_transform(target_frame, source_frame, time, timeout)``; default: a
        ``tf2_ros.Buffer`` filled by a ``TransformListener`` when tf2_ros is installed, else
        none (poses in other frames are refused)."""
        super().__init__(node_name, **kwargs)
        # The computation runs in a thread of this process; a short GIL switch interval lets
        # the executor's threads take joint states in between its Python steps.
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL))
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
        try:
            self._config = build_config(self._current_values())
        except ConfigError as exc:
            self.get_logger().fatal(f"cannot start: {exc}")
            self.destroy_node()
            raise

        self._cond = threading.Condition()
        self._stopping = threading.Event()
        self._changed_at = math.nan
        self._dirty = False
        self._joints: dict[str, float] = {}
        self._joint_stamps: dict[str, int] = {}  # newest stamp applied to each joint (ns)
        self._stamp_ns = 0
        self._retry_at = 0.0  # monotonic time before which the monitor does not compute again
        self._received: float | None = None
        self._position = self._config.position.copy()
        self._orientation = self._config.orientation.copy()
        self._stats = _Stats()
        self._cache = _ResultCache()
        self._last_inputs: tuple | None = None  # (version, joints, position, orientation)
        self._last_unknown_detail: str | None = None
        self._unknown_names = joint_names.UnknownNames()  # names not of the hand, reported once
        self._query_slots = threading.BoundedSemaphore(int(self._config.max_concurrent_queries))
        self._tf_buffer = tf_buffer
        self._tf_listener = None
        if tf_buffer is None and tf2_ros is not None:
            self._tf_buffer = tf2_ros.Buffer()
            self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self)

        self._intake_group = MutuallyExclusiveCallbackGroup()
        self._service_group = ReentrantCallbackGroup()
        self._verdict_pub = self.create_publisher(CageVerdict, "~/verdict", LATEST_STATE_QOS)
        self._components_pub = self.create_publisher(UInt32, "~/free_components", LATEST_STATE_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, "~/markers", LATEST_STATE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                 JOINT_STATES_QOS, callback_group=self._intake_group)
        # a pose in another frame may wait up to transform_timeout for tf2: not in the intake
        self.create_subscription(PoseStamped, "~/object_pose", self._on_object_pose,
                                 OBJECT_POSE_QOS, callback_group=MutuallyExclusiveCallbackGroup())
        # the node's default group, which also serves the parameter services: an object from a
        # topic and a parameter change never build a configuration at the same time
        self.create_subscription(SolidPrimitive, "~/object", self._on_object, OBJECT_QOS)
        self.create_subscription(Mesh, "~/object_mesh", self._on_object_mesh, OBJECT_QOS)
        self._description_status = ""  # '' or why the last robot_description message was refused
        if self._config.subscribe_robot_description:  # default group: serialised with parameters
            self.create_subscription(String, "robot_description", self._on_robot_description,
                                     ROBOT_DESCRIPTION_QOS)
        self.create_service(CheckCage, "~/check_cage", self._on_check_cage,
                            callback_group=self._service_group)
        self.create_timer(float(self._config.diagnostics_period), self._publish_diagnostics,
                          callback_group=self._intake_group)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._publish_verdict(unknown_verdict(
            "waiting for joint_states", self._config.base_frame, self.get_clock().now().to_msg()))
        self._worker = threading.Thread(target=self._worker_loop, name="cage_monitor", daemon=True)
        self._worker.start()
        cfg = self._config
        self.get_logger().info(
            f"monitoring hand {cfg.hand.name!r} ({len(cfg.hand.joint_names)} joints, frame "
            f"{cfg.base_frame!r}), object {cfg.obj.source}, grid {cfg.grid.voxel_size:g} m x "
            f"{cfg.grid.orientations} orientations, {cfg.mode} mode")

    # ------------------------------------------------------------------ public helpers

    @property
    def config(self) -> NodeConfig:
        return self._config

    def executor_threads(self) -> int:
        """Threads an executor needs so that queued service calls never starve the intake."""
        return int(self._config.max_queued_queries) + 3

    def joint_positions(self) -> dict[str, float]:
        """The merged joint positions received so far (hand joints only), a copy."""
        with self._cond:
            return dict(self._joints)

    def stats(self) -> _Stats:
        """Counters and the last computation's figures, a copy."""
        with self._cond:
            return self._stats.copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The monitored object's ``(position, orientation)`` in the base frame, copies."""
        with self._cond:
            return self._position.copy(), self._orientation.copy()

    def latest_stamp_ns(self) -> int:
        """Stamp (ns) of the newest joint state accepted (0 before any)."""
        with self._cond:
            return self._stamp_ns

    def stop(self) -> None:
        """Abandon running computations and stop the monitor worker (idempotent, any thread).

        Waiting service calls are answered "the node is shutting down" at once; a running
        computation ends at its next progress step (it runs in a daemon thread)."""
        stopping = getattr(self, "_stopping", None)
        if stopping is not None and not stopping.is_set():
            stopping.set()
            with self._cond:
                self._cond.notify_all()

    def destroy_node(self, join_timeout: float = STOP_JOIN_S):
        """:meth:`stop`, wait up to ``join_timeout`` s for the monitor worker, then destroy."""
        self.stop()
        worker = getattr(self, "_worker", None)
        if worker is not None and worker.is_alive() and worker is not threading.current_thread():
            worker.join(timeout=join_timeout)
        return super().destroy_node()

    @property
    def _dirty(self) -> bool:
        """Has an input changed since the monitor's last snapshot?  (Set under ``_cond``.)

        Setting it true also records when (``_changed_at``): every input — a joint state, an
        object pose, a parameter change — marks the state dirty, so the verdict's latency is
        measured from the newest input it answers, not from the last joint state."""
        return self._dirty_flag

    @_dirty.setter
    def _dirty(self, value: bool) -> None:
        self._dirty_flag = bool(value)
        if value:
            self._changed_at = time.monotonic()

    # ------------------------------------------------------------------ parameters

    def _current_values(self) -> dict:
        return {name: self.get_parameter(name).value for name in PARAMETER_NAMES}

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a parameter change by building the whole new configuration."""
        changed = {p.name: p.value for p in params if p.name in PARAMETER_NAMES}
        if not changed:
            return SetParametersResult(successful=True)
        values = dict(self._config.values)
        values.update(changed)
        try:
            cfg = build_config(values, previous=self._config)
        except ConfigError as exc:
            self.get_logger().warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        except Exception as exc:  # a bug must not take the parameter service down
            self.get_logger().error(f"parameter change refused (internal error): {exc!r}")
            return SetParametersResult(successful=False, reason=f"internal error: {exc!r}")
        with self._cond:
            hand_changed = cfg.hand is not self._config.hand
            if hand_changed or cfg.names != self._config.names:
                self._unknown_names.clear()
            self._config = cfg
            if hand_changed:
                keep = set(cfg.hand.joint_names)
                self._joints = {k: q for k, q in self._joints.items() if k in keep}
                self._joint_stamps = {k: t for k, t in self._joint_stamps.items() if k in keep}
            if {"object_position", "object_orientation"} & changed.keys():
                self._position = cfg.position.copy()
                self._orientation = cfg.orientation.copy()
            self._dirty = True
            self._cond.notify_all()
        self.get_logger().info(f"parameters changed: {', '.join(sorted(changed))}")
        return SetParametersResult(successful=True)

    def _on_robot_description(self, msg: String) -> None:
        """A new description on the robot_description topic becomes the robot_description
        parameter (validated like any change: a bad one is refused and the old hand kept)."""
        try:
            if msg.data == self._config.values["robot_description"]:
                return
            result = self.set_parameters([Parameter("robot_description", Parameter.Type.STRING,
                                                    msg.data)])[0]
            self._description_status = "" if result.successful else f"refused: {result.reason}"
            if result.successful:
                self.get_logger().info(f"robot_description: now monitoring hand {self._config.hand.name!r}")
        except Exception as exc:  # a bug must not reach the executor
            self._internal_error("robot_description callback", exc)

    # ------------------------------------------------------------------ intake

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            self.take_joint_state(msg)
        except Exception as exc:  # a bug must not reach the executor (it would end spin())
            self._internal_error("joint_states callback", exc)

    def take_joint_state(self, msg: JointState) -> tuple[str, str]:
        """Apply one ``joint_states`` message (the intake; see the module docstring).

        Returns ``(outcome, reason)``: outcome ``'accepted'``, ``'ignored'`` (none of the
        hand's joints) or ``'refused'`` (the state is unchanged); reason says why ('' when
        accepted without remark).  Warnings are throttled; every outcome is counted.
        """
        cfg = self._config
        try:
            names = cfg.names.apply(msg.name) if len(msg.name) <= MAX_JOINT_NAMES else msg.name
            update = joint_update(names, msg.position, cfg.limits, msg.velocity, msg.effort,
                                  tolerance=cfg.limit_tolerance)
            stamp_ns = check_stamp(msg.header.stamp)
        except (IntakeError, joint_names.JointNameError) as exc:
            if isinstance(exc, OutOfLimitsError):
                with self._cond:
                    self._stats.joint_states_out_of_limits += 1
            return self._refuse_joint_state(f"joint_states: {exc}")
        unknown = update.ignored and self._unknown_names.report(update.ignored, cfg.hand.joint_names)
        if unknown:
            self.get_logger().warning(f"joint_states: {unknown}; map names with the joint_renames, "
                                      "joint_renames_file, joint_strip_prefix, joint_add_prefix parameters")
        if not update.positions:
            with self._cond:
                self._stats.joint_states_ignored += 1
                none_yet = not self._joints
            if none_yet:  # a hint for mismatched names; silent once the hand's joints arrive
                self.get_logger().warning(
                    f"joint_states: a message naming {short_list(msg.name, 4)} has none of the hand's "
                    f"joints ({short_list(cfg.hand.joint_names, 4)}); ignored",
                    throttle_duration_sec=WARN_THROTTLE_S)
            return "ignored", "none of the hand's joints"
        now_ns = self.get_clock().now().nanoseconds
        if stamp_ns == 0:
            stamp_ns = now_ns
        notes = []
        if update.clamped:
            notes.append(f"position(s) of {short_list(update.clamped)} outside the URDF limits; "
                         "clamped into them")
        ahead = False
        with self._cond:
            newest = max((self._joint_stamps[j] for j in update.positions if j in self._joint_stamps),
                         default=None)
            order = stamp_order(stamp_ns, newest)
            if order == "late":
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
                s.stamp_resets += order == "reset"
                ahead = now_ns > 0 and stamp_ns - now_ns > STAMP_FUTURE_WARN_NS
                s.stamps_in_future += ahead
                self._dirty = True
                self._cond.notify_all()
        if order == "late":
            return self._refuse_joint_state(
                f"joint_states: stamp {stamp_ns * 1e-9:.9f} s is {(newest - stamp_ns) * 1e-9:.3f} s older "
                "than the newest state already applied to these joints: a late (out-of-order) message; "
                "dropped, the newer state is kept")
        if order == "reset":
            notes.append(f"stamp jumped back by {(newest - stamp_ns) * 1e-9:.3f} s: taken as a clock reset "
                         "(a bag replayed in a loop, a simulation reset); accepted")
        if ahead:
            notes.append(f"stamp is {(stamp_ns - now_ns) * 1e-9:.3f} s ahead of the node's clock "
                         "(clocks not synchronised, or use_sim_time differs from the publisher's); accepted")
        for note in notes:
            self.get_logger().warning(f"joint_states: {note}", throttle_duration_sec=WARN_THROTTLE_S)
        return "accepted", "; ".join(notes)

    def _refuse_joint_state(self, reason: str) -> tuple[str, str]:
        with self._cond:
            self._stats.joint_states_refused += 1
            self._stats.last_refusal = reason
        self.get_logger().warning(reason, throttle_duration_sec=WARN_THROTTLE_S)
        return "refused", reason

    def _on_object_pose(self, msg: PoseStamped) -> None:
        try:
            self.take_object_pose(msg)
        except Exception as exc:  # a bug must not reach the executor
            self._internal_error("~/object_pose callback", exc)

    def take_object_pose(self, msg: PoseStamped) -> tuple[str, str]:
        """Apply one ``~/object_pose`` message; returns ``(outcome, reason)`` as
        :meth:`take_joint_state` does (outcome ``'accepted'`` or ``'refused'``)."""
        cfg = self._config
        try:
            position, orientation = self._pose_in_base(msg, cfg, "~/object_pose")
        except _Refusal as exc:
            with self._cond:
                self._stats.object_poses_refused += 1
                self._stats.last_refusal = str(exc)
            self.get_logger().warning(str(exc), throttle_duration_sec=WARN_THROTTLE_S)
            return "refused", str(exc)
        with self._cond:
            self._position, self._orientation = position, orientation
            self._stats.object_poses_accepted += 1
            self._dirty = True
            self._cond.notify_all()
        return "accepted", ""

    def _on_object(self, msg: SolidPrimitive) -> None:
        try:
            self.take_object(msg)
        except Exception as exc:  # a bug must not reach the executor
            self._internal_error("~/object callback", exc)

    def _on_object_mesh(self, msg: Mesh) -> None:
        try:
            self.take_object(msg)
        except Exception as exc:  # a bug must not reach the executor
            self._internal_error("~/object_mesh callback", exc)

    def take_object(self, msg) -> tuple[str, str]:
        """Make ``msg`` (``shape_msgs/SolidPrimitive`` from ``~/object`` or ``shape_msgs/Mesh``
        from ``~/object_mesh``) the monitored object; returns ``(outcome, reason)`` as
        :meth:`take_joint_state` does.  A refused object changes nothing (the old one stays);
        the reason goes to the log and to ``last_refusal`` on /diagnostics."""
        topic = "~/object_mesh" if isinstance(msg, Mesh) else "~/object"
        cfg = self._config
        note = ""
        try:
            if topic == "~/object_mesh":
                obj, report, key = mesh_from_msg(msg, topic)
                note = mesh_notes(report, topic)
            else:
                obj = object_from_msg(msg)
                key = ("primitive", obj.kind, tuple(obj.dimensions))
            new = build_config(cfg.values, previous=cfg, object_override=(obj, ("topic",) + key))
        except (ShapeError, ConfigError) as exc:
            text = str(exc) if str(exc).startswith(topic) else f"{topic}: {exc}"
            reason = f"{text}; the monitored object ({cfg.obj.source}) is kept"
            with self._cond:
                self._stats.objects_refused += 1
                self._stats.last_refusal = reason
            self.get_logger().warning(reason, throttle_duration_sec=WARN_THROTTLE_S)
            return "refused", reason
        with self._cond:
            self._config = new
            self._stats.objects_accepted += 1
            self._dirty = True
            self._cond.notify_all()
        self.get_logger().info(f"monitored object replaced from {topic}: {obj.source}"
                               + (f" ({note})" if note else ""))
        return "accepted", note

    def _internal_error(self, where: str, exc: BaseException) -> str:
        """Count and log an unexpected exception (with its traceback); returns its text."""
        text = _exc_text(exc)
        with self._cond:
            self._stats.internal_errors += 1
            self._stats.last_error = f"{where}: internal error: {text}"
            self._stats.last_error_time = time.monotonic()
        if not self._stopping.is_set():
            self.get_logger().error(f"{where}: internal error: {text}\n{traceback.format_exc(limit=8)}",
                                    throttle_duration_sec=WARN_THROTTLE_S)
        return text

    def _pose_in_base(self, msg: PoseStamped, cfg: NodeConfig, what: str) -> tuple[np.ndarray, np.ndarray]:
        """The pose of ``msg`` in the base frame (transformed with tf2 from another frame);
        raises :class:`_Refusal`."""
        frame = msg.header.frame_id
        if frame not in ("", cfg.base_frame) and self._tf_buffer is None:
            raise _Refusal(f"{what}: header.frame_id is {shown(frame)}, but poses must be in the hand's "
                           f"base frame {cfg.base_frame!r} (or empty): tf2_ros is not installed, so the "
                           "node cannot transform them; transform the pose first")
        position, orientation = pose_to_arrays(msg.pose)
        if not np.all(np.isfinite(position)):
            raise _Refusal(f"{what}: position must be 3 finite numbers (m), got {position.tolist()}")
        try:
            orientation = normalize_quaternion(orientation, f"{what}: orientation")
        except QueryError as exc:
            raise _Refusal(str(exc)) from None
        if frame not in ("", cfg.base_frame):
            position, orientation = self._transform_to_base(msg, position, orientation, cfg, what)
        return position, orientation

    def _transform_to_base(self, msg: PoseStamped, position, orientation, cfg: NodeConfig,
                           what: str) -> tuple[np.ndarray, np.ndarray]:
        """``(position, orientation)`` given in ``msg.header.frame_id``, in the base frame: the
        tf2 transform at ``header.stamp`` (0: the latest), waited for up to
        ``transform_timeout``."""
        frame = msg.header.frame_id
        try:
            stamp_ns = check_stamp(msg.header.stamp, f"{what}: header.stamp")
        except IntakeError as exc:
            raise _Refusal(str(exc)) from None
        timeout = float(cfg.transform_timeout)
        try:
            tf = self._tf_buffer.lookup_transform(
                cfg.base_frame, frame, RosTime(nanoseconds=stamp_ns, clock_type=self.get_clock().clock_type),
                Duration(seconds=timeout))
            return apply_transform(*transform_to_arrays(tf.transform), position, orientation)
        except Exception as exc:  # noqa: BLE001 - tf2's TransformException and kin, a bad transform
            raise _Refusal(f"{what}: cannot transform the pose from {shown(frame)} into the base frame "
                           f"{cfg.base_frame!r} (waited up to {timeout:g} s): {_exc_text(exc)}") from None

    # ------------------------------------------------------------------ the monitor worker

    def _worker_loop(self) -> None:
        """The monitor worker: compute the newest state whenever there is one; never dies."""
        while not self._stopping.is_set():
            try:
                snap = self._next_snapshot()
                if snap is None:
                    return
                try:
                    self._monitor_step(snap)
                except _Cancelled:
                    continue
                except BaseException as exc:  # a bug (any exception, SystemExit too): report, keep serving
                    if self._stopping.is_set():
                        return
                    text = self._internal_error("monitor", exc)
                    self._last_inputs = None  # the next state is computed, even if unchanged
                    with self._cond:
                        self._retry_at = time.monotonic() + ERROR_RETRY_S
                    self._record_failure(f"internal error in the monitor: {text}", snap)
            except Exception:  # the reporting itself failed: the thread must still not die
                if self._stopping.is_set():
                    return
                with self._cond:
                    self._cond.wait(ERROR_RETRY_S)

    def _next_snapshot(self) -> _Snapshot | None:
        """Wait for a new state (and the end of an error back-off); ``None`` when stopping."""
        with self._cond:
            while True:
                self._cond.wait_for(lambda: self._dirty or self._stopping.is_set())
                if self._stopping.is_set():
                    return None
                pause = self._retry_at - time.monotonic()
                if pause <= 0:
                    break
                self._cond.wait(pause)  # stop() wakes this
            self._dirty = False
            return _Snapshot(self._config, dict(self._joints), self._stamp_ns, self._received,
                             self._position.copy(), self._orientation.copy(),
                             changed=self._changed_at)

    def _monitor_step(self, snap: _Snapshot) -> None:
        cfg = snap.config
        stamp = ns_to_stamp(snap.stamp_ns)
        if not snap.joints:
            return  # the latched "waiting for joint_states" verdict stands
        missing = [j for j in cfg.hand.joint_names if j not in snap.joints]
        if missing and cfg.require_all_joints:
            detail = (f"waiting for {len(missing)} of the hand's {len(cfg.hand.joint_names)} joints on "
                      f"joint_states: {_short_list(missing)}")
            if detail != self._last_unknown_detail:
                self._last_unknown_detail = detail
                self._publish_verdict(unknown_verdict(detail, cfg.base_frame, stamp))
            return
        joints = self._full_posture(cfg, snap.joints)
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
                raise _Cancelled()

        quick = cfg.mode == "certified" and 0 < float(cfg.quick_time_budget) < float(cfg.time_budget)
        if quick and self._cache.get(self._cache_key(cfg, joints, cfg.obj_key, snap.position,
                                                     snap.orientation, cfg.grid, cfg.mode,
                                                     float(cfg.time_budget))) is not None:
            quick = False  # the full answer is known: publish it alone
        result = self._answer(snap, joints, cancel, cfg.quick_time_budget if quick else None)
        if not quick or result is None or result.verdict.name != "UNCERTAIN":
            return
        if self._moved_since(cfg, joints, snap):
            # the hand moved on: its newest state comes first; should it come back to this
            # state, the refinement is still owed, so the state is not marked as done
            self._last_inputs = None
            return

        def cancel_refinement(_done, _total):
            cancel(_done, _total)
            if self._moved_since(cfg, joints, snap):  # a newer state matters more
                raise _Cancelled()

        with self._cond:
            self._stats.refinements += 1
        self._answer(snap, joints, cancel_refinement, None)

    def _moved_since(self, cfg: NodeConfig, joints: dict, snap: _Snapshot) -> bool:
        """Has a state arrived since ``snap`` that differs from it by more than the
        tolerances (a hand holding still keeps publishing the same joint states)?"""
        with self._cond:
            if not self._dirty:
                return False
            current = self._full_posture(cfg, self._joints)
            position, orientation = self._position.copy(), self._orientation.copy()
        return (max_joint_change(current, joints) > cfg.joint_tolerance
                or pose_change(cfg.obj, snap.position, snap.orientation, position, orientation)
                > cfg.pose_tolerance)

    def _answer(self, snap: _Snapshot, joints: dict, cancel, time_budget):
        """Compute and publish the verdict of ``snap`` (and its markers): the result, or
        ``None`` when the computation failed (an UNKNOWN verdict is published then)."""
        cfg = snap.config
        stamp = ns_to_stamp(snap.stamp_ns)
        try:
            result, geometry = self._evaluate(cfg, joints, cfg.obj, cfg.obj_key, snap.position,
                                              snap.orientation, cfg.grid, cfg.mode, cancel,
                                              time_budget=time_budget)
        except _Cancelled:
            self._last_inputs = None
            raise
        except (QueryError, HandError, ShapeError, ValueError, MemoryError) as exc:
            self._record_failure(str(exc), snap)
            return None
        msg = verdict_to_msg(result, cfg.base_frame, stamp)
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
        self._publish_verdict(msg)
        if changed:  # one line per verdict change, not one per message
            self.get_logger().info(
                f"verdict {result.verdict.name}{' (certified)' if result.certified else ''}: "
                f"{result.free_components} free components, {result.compute_time:.2f} s — {result.detail}")
        if cfg.publish_markers:
            try:  # markers are a picture of the verdict: a failure here must not replace it
                markers = build_markers(geometry, cfg.obj, snap.position, snap.orientation, result,
                                        cfg.base_frame, stamp, max_voxels=int(cfg.max_marker_voxels))
            except Exception as exc:
                with self._cond:
                    self._stats.markers_failed += 1
                self._internal_error("markers", exc)
                return result
            self._publish(self._markers_pub, markers)
        return result

    def _record_failure(self, reason: str, snap: _Snapshot) -> None:
        if self._stopping.is_set():
            return
        cfg = snap.config
        with self._cond:
            s = self._stats
            s.computations_failed += 1
            s.last_error = reason
            s.last_error_time = time.monotonic()
            s.last_failed = True
            s.last_verdict = "UNKNOWN"
        self._publish_verdict(unknown_verdict(f"cannot compute: {reason}", cfg.base_frame,
                                              ns_to_stamp(snap.stamp_ns)))
        self.get_logger().warning(f"monitor: {reason}", throttle_duration_sec=WARN_THROTTLE_S)

    @staticmethod
    def _full_posture(cfg: NodeConfig, given: dict) -> dict:
        defaults = cfg.hand.default_positions()
        return {j: float(given.get(j, defaults[j])) for j in cfg.hand.joint_names}

    @staticmethod
    def _cache_key(cfg: NodeConfig, joints: dict, obj_key, position, orientation, grid: GridSpec,
                   mode: str, budget: float) -> tuple:
        return (cfg.hand, obj_key, tuple(joints[j] for j in cfg.hand.joint_names),
                tuple(np.round(position, 12)), tuple(np.round(orientation, 12)), grid, mode,
                int(cfg.memory_budget), float(budget))

    def _evaluate(self, cfg: NodeConfig, joints: dict, obj, obj_key, position, orientation,
                  grid: GridSpec, mode: str, progress, time_budget: float | None = None):
        """``(CageResult, HandGeometry)`` of one query; identical inputs come from the cache.

        ``time_budget``: certified mode's budget (default the ``time_budget`` parameter)."""
        budget = float(cfg.time_budget if time_budget is None else time_budget)
        key = self._cache_key(cfg, joints, obj_key, position, orientation, grid, mode, budget)
        hit = self._cache.get(key)
        if hit is not None:
            with self._cond:
                self._stats.cache_hits += 1
            return hit
        geometry = cfg.hand.geometry(joints)
        result = check_cage(geometry, obj, position, orientation, grid=grid, mode=mode,
                            progress=progress, memory_budget=int(cfg.memory_budget),
                            time_budget=budget)
        self._cache.put(key, (result, geometry))
        return result, geometry

    # ------------------------------------------------------------------ outputs

    def _publish(self, publisher, msg) -> None:
        if self._stopping.is_set() or not self.context.ok():
            return
        try:
            publisher.publish(msg)
        except Exception as exc:  # the context may be shutting down under us
            if not self._stopping.is_set() and self.context.ok():
                self.get_logger().error(f"publish failed: {exc!r}")

    def _publish_verdict(self, msg: CageVerdict) -> None:
        self._publish(self._verdict_pub, msg)
        self._publish(self._components_pub, UInt32(data=int(msg.free_components)))

    def _publish_diagnostics(self) -> None:
        try:
            self._publish(self._diag_pub, self.diagnostics())
        except Exception as exc:  # a bug must not reach the executor
            self._internal_error("diagnostics", exc)

    def diagnostics(self) -> DiagnosticArray:
        """The ``/diagnostics`` message of this moment (see the README)."""
        cfg = self._config
        with self._cond:
            s = self._stats.copy()
            received = self._received
            n_missing = sum(1 for j in cfg.hand.joint_names if j not in self._joints)
        now = time.monotonic()
        status = DiagnosticStatus(name=f"{self.get_name()}: caging monitor",
                                  hardware_id=cfg.hand.name)
        if s.last_failed:
            status.level, status.message = DiagnosticStatus.ERROR, f"computation failed: {s.last_error}"
        elif received is None:
            status.level, status.message = DiagnosticStatus.WARN, "no joint state received yet"
        elif n_missing and cfg.require_all_joints:
            status.level, status.message = DiagnosticStatus.WARN, f"waiting for {n_missing} joints"
        else:
            status.level, status.message = DiagnosticStatus.OK, f"verdict {s.last_verdict}"
        values = {
            "verdict": s.last_verdict,
            "state_age": "" if received is None else f"{now - received:.3f}",
            "compute_time": _fmt(s.last_compute_time),
            "verdict_latency": _fmt(s.last_latency),
            "last_error": s.last_error,
            "last_error_age": "" if s.last_error_time is None else f"{now - s.last_error_time:.1f}",
            "joints_missing": str(n_missing),
            "joint_states_accepted": str(s.joint_states_accepted),
            "joint_states_refused": str(s.joint_states_refused),
            "joint_states_late": str(s.joint_states_late),
            "joint_states_ignored": str(s.joint_states_ignored),
            "joint_states_clamped": str(s.joint_states_clamped),
            "joint_states_out_of_limits": str(s.joint_states_out_of_limits),
            "stamp_resets": str(s.stamp_resets),
            "stamps_in_future": str(s.stamps_in_future),
            "object_poses_accepted": str(s.object_poses_accepted),
            "object_poses_refused": str(s.object_poses_refused),
            "object": cfg.obj.source,
            "objects_accepted": str(s.objects_accepted),
            "objects_refused": str(s.objects_refused),
            "last_refusal": s.last_refusal,
            "computations": str(s.computations),
            "refinements": str(s.refinements),
            "computations_failed": str(s.computations_failed),
            "internal_errors": str(s.internal_errors),
            "cache_hits": str(s.cache_hits),
            "queries_answered": str(s.queries_answered),
            "queries_refused": str(s.queries_refused),
            "queries_in_flight": str(s.queries_in_flight),
            "grid": f"{cfg.grid.voxel_size:g} m x {cfg.grid.orientations} orientations, {cfg.mode}",
            "hand": cfg.hand.name,
            "robot_description": self._description_status,
        }
        if self._description_status and status.level == DiagnosticStatus.OK:
            status.level = DiagnosticStatus.WARN
            status.message = f"robot_description {self._description_status}"[:MAX_ERROR_CHARS]
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        return msg

    # ------------------------------------------------------------------ the service

    def answer(self, request: CheckCage.Request) -> CheckCage.Response:
        """Answer one ``~/check_cage`` request in this thread (what the service does)."""
        return self._on_check_cage(request, CheckCage.Response())

    def _on_check_cage(self, request: CheckCage.Request, response: CheckCage.Response):
        cfg = self._config
        with self._cond:
            busy = self._stats.queries_in_flight >= int(cfg.max_queued_queries)
            if not busy:
                self._stats.queries_in_flight += 1
        if busy:
            return self._refuse(response, cfg, f"busy: {cfg.max_queued_queries} queries are being "
                                               "answered or waiting; try again later")
        try:
            query = self._prepare_query(request, cfg)

            def cancel(_done, _total):
                if self._stopping.is_set():
                    raise _Cancelled()

            def compute():
                return self._evaluate(cfg, query["joints"], query["obj"], query["obj_key"],
                                      query["position"], query["orientation"], query["grid"],
                                      query["mode"], cancel)

            self._acquire_query_slot()
            try:
                result, _ = self._outside_executor(compute)
            finally:
                self._query_slots.release()
            response.success = True
            response.message = query["notes"]
            response.verdict = verdict_to_msg(result, cfg.base_frame, query["stamp"])
            with self._cond:
                self._stats.queries_answered += 1
            return response
        except _Refusal as exc:
            return self._refuse(response, cfg, str(exc))
        except (QueryError, HandError, ShapeError) as exc:
            return self._refuse(response, cfg, str(exc))
        except _Cancelled:
            return self._refuse(response, cfg, "the node is shutting down")
        except MemoryError:
            return self._refuse(response, cfg, "out of memory while answering; use a coarser grid")
        except ValueError as exc:  # the engine refusing a grid (e.g. fewer than 3 voxels in the box)
            return self._refuse(response, cfg, _exc_text(exc, with_type=False))
        except BaseException as exc:  # a bug (SystemExit too) must not reach the executor
            text = self._internal_error("check_cage", exc)
            return self._refuse(response, cfg, f"internal error: {text}")
        finally:
            with self._cond:
                self._stats.queries_in_flight -= 1

    def _acquire_query_slot(self) -> None:
        """Wait for one of the ``max_concurrent_queries`` slots; :class:`_Cancelled` on stop."""
        while not self._query_slots.acquire(timeout=0.1):
            if self._stopping.is_set():
                raise _Cancelled()
        if self._stopping.is_set():
            self._query_slots.release()
            raise _Cancelled()

    def _outside_executor(self, fn):
        """``fn()`` computed in a daemon thread; this (executor) thread waits for it, but gives
        up with :class:`_Cancelled` as soon as the node stops, so that neither the executor
        nor the interpreter's exit waits for a computation (``fn`` stops at its next progress
        step)."""
        box: dict = {}

        def run():
            try:
                box["value"] = fn()
            except BaseException as exc:  # handed to the waiting thread
                box["error"] = exc
            finally:
                with self._cond:
                    box["done"] = True
                    self._cond.notify_all()

        threading.Thread(target=run, name="cage_query", daemon=True).start()
        with self._cond:
            self._cond.wait_for(lambda: "done" in box or self._stopping.is_set())
        if "done" not in box:
            raise _Cancelled()
        if "error" in box:
            raise box["error"]
        return box["value"]

    def _refuse(self, response, cfg: NodeConfig, message: str):
        response.success = False
        response.message = message
        response.verdict = unknown_verdict(message, cfg.base_frame)
        with self._cond:
            self._stats.queries_refused += 1
        return response

    def _prepare_query(self, req: CheckCage.Request, cfg: NodeConfig) -> dict:
        """Validate a request and resolve its defaults; raises :class:`_Refusal`."""
        position, orientation = self._pose_in_base(req.object_pose, cfg, "object_pose")
        hand = cfg.hand
        js = req.joint_state
        if len(js.name) == 0:
            if len(js.position):
                raise _Refusal(f"joint_state has {len(js.position)} positions but no names")
            with self._cond:
                latest = dict(self._joints)
                stamp_ns = self._stamp_ns
                received = self._received is not None
            if not received:
                raise _Refusal("no joint state received yet on joint_states; send the posture to "
                               "test in joint_state (a what-if query) or wait for the hand's joint states")
            given: dict = {}
            stamp = ns_to_stamp(stamp_ns)
        else:
            given = self._what_if_joints(js, cfg)
            with self._cond:
                latest = dict(self._joints)
            stamp = js.header.stamp
        merged = {**latest, **given}
        missing = [j for j in hand.joint_names if j not in merged]
        if missing and cfg.require_all_joints:
            raise _Refusal(f"joint_state: {len(missing)} of the hand's joints are neither in the request "
                           f"nor received on joint_states: {_short_list(missing)} (send them, or set "
                           "require_all_joints to false to use their URDF defaults)")
        joints = self._full_posture(cfg, merged)

        notes = ""
        if len(req.object_mesh.triangles):
            try:
                obj, report, obj_key = mesh_from_msg(req.object_mesh, "object_mesh")
            except ShapeError as exc:
                raise _Refusal(str(exc)) from None
            notes = mesh_notes(report, "object_mesh")
        elif req.object.type == 0:
            obj, obj_key = cfg.obj, cfg.obj_key
        else:
            try:
                obj = object_from_msg(req.object)
            except ShapeError as exc:
                raise _Refusal(f"object: {exc}") from None
            obj_key = ("primitive", obj.kind, tuple(obj.dimensions))

        n = int(req.orientation_samples) or cfg.grid.orientations
        if n not in orientations.VALID_SIZES:
            raise _Refusal(f"orientation_samples must be 0 (the node's default, {cfg.grid.orientations}) "
                           f"or one of {', '.join(map(str, orientations.VALID_SIZES))}; got {n}")
        voxel = float(req.voxel_size)
        lo, hi = _VOXEL_RANGE
        if not (voxel == 0 or lo <= voxel <= hi):
            raise _Refusal(f"voxel_size must be 0 (the node's default, {cfg.grid.voxel_size:g} m) or a "
                           f"finite size from {lo:g} to {hi:g} in metres; got {voxel}")
        grid = GridSpec(voxel_size=voxel or cfg.grid.voxel_size, box_size=cfg.grid.box_size,
                        orientations=n)
        mode = "nominal" if req.nominal else "certified"
        if len(req.object_mesh.vertices) and not len(req.object_mesh.triangles):
            notes = (f"object_mesh has {len(req.object_mesh.vertices)} vertices but no triangles: "
                     "ignored, object used")
        return dict(joints=joints, obj=obj, obj_key=obj_key, position=position,
                    orientation=orientation, grid=grid, mode=mode, stamp=stamp, notes=notes)

    @staticmethod
    def _what_if_joints(js: JointState, cfg: NodeConfig) -> dict:
        hand = cfg.hand
        if len(js.name) != len(js.position):
            raise _Refusal(f"joint_state has {len(js.name)} names but {len(js.position)} positions")
        try:
            check_joint_arrays(js.name, js.position, js.velocity, js.effort, what="joint_state")
        except IntakeError as exc:
            raise _Refusal(str(exc)) from None
        names, values = list(js.name), [float(v) for v in js.position]
        known = set(hand.joint_names)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise _Refusal(f"joint_state: unknown joint name(s) {short_list(map(repr, unknown))}; hand "
                           f"{hand.name!r} has {len(known)} joints: {_short_list(hand.joint_names)}")
        bad = [f"{n}={v}" for n, v in zip(names, values) if not math.isfinite(v)]
        if bad:
            raise _Refusal(f"joint_state: positions must be finite numbers: {short_list(bad)}")
        limits = cfg.limits
        out = [f"{n}={v:g} not in [{limits[n][0]:g}, {limits[n][1]:g}]"
               for n, v in zip(names, values) if not limits[n][0] <= v <= limits[n][1]]
        if out:
            raise _Refusal(f"joint_state: outside the joint limits (rad or m): {short_list(out)}")
        return dict(zip(names, values))


_short_list = short_list
#: the voxel_size parameter's range, which a request's voxel_size must also respect
_VOXEL_RANGE = next(p.float_range for p in PARAMETERS if p.name == "voxel_size")


def _exc_text(exc: BaseException, with_type: bool = True) -> str:
    """``Type: message`` of an exception, cut to :data:`MAX_ERROR_CHARS`."""
    text = f"{type(exc).__name__}: {exc}" if with_type else str(exc)
    return text if len(text) <= MAX_ERROR_CHARS else text[:MAX_ERROR_CHARS] + "…"


def _fmt(x: float) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.3f}"


# =============================================================================== main


def make_executor(node: CageNode) -> MultiThreadedExecutor:
    """A ``MultiThreadedExecutor`` with enough threads for ``node`` (see :meth:`executor_threads`)."""
    executor = MultiThreadedExecutor(num_threads=node.executor_threads(), context=node.context)
    executor.add_node(node)
    return executor


#: at the end of the process: how long the engine's workers may take to finish their chunk (s)
WORKER_GRACE_S = 0.25
#: at the end of the process: how long main() waits for the monitor worker (s); a running
#: computation stops only at its next progress step, and it runs in a daemon thread
STOP_JOIN_AT_EXIT_S = 0.05
#: at the end of the process: the interpreter's own exit may take this long (s) before
#: os._exit ends it (see :func:`_exit_watchdog`)
EXIT_WATCHDOG_S = 0.5


def stop_engine_workers(grace: float = WORKER_GRACE_S) -> int:
    """End the engine's worker processes: each may finish its running chunk within ``grace``
    seconds, then it is terminated.  Returns how many had to be terminated.

    (``parallel.shutdown`` alone cancels the queued chunks but the interpreter's exit waits
    for the running ones — seconds on a fine grid.)  Only for the end of the process:
    computations still using the pool fail or fall back to this process."""
    from multiprocessing.connection import wait

    # Abandoned computations that lose their pool finish in this process; this keeps them
    # (and anything else) from starting a new pool while the interpreter exits
    # (CAGE_ROS_WORKERS=1 disables the pool, see cage_ros.engine.parallel).
    os.environ["CAGE_ROS_WORKERS"] = "1"
    parallel.shutdown(wait=False)
    children = multiprocessing.active_children()  # the pool's workers: the node starts no others
    deadline = time.monotonic() + grace
    pending = {p.sentinel: p for p in children}
    while pending and time.monotonic() < deadline:  # a worker's sentinel is ready once it ended
        for ready in wait(list(pending), timeout=max(0.0, deadline - time.monotonic())):
            pending.pop(ready, None)
    for proc in pending.values():
        proc.terminate()
    return len(pending)


def _exit_watchdog(status: int, delay: float = EXIT_WATCHDOG_S) -> None:
    """End the process with ``status`` if the interpreter's exit still runs ``delay`` s from now.

    The exit joins the worker pool's manager thread, which can block for good when a worker
    was terminated while it was sending a result (a partial message in the pipe); everything
    that matters (ROS, the workers) has been shut down by then.  A daemon thread: when the
    exit goes well, it simply ends with the process."""
    def run():
        time.sleep(delay)
        try:
            sys.stderr.write(f"cage_node: the interpreter's exit did not finish within {delay:g} s "
                             "(an engine worker ended mid-message?); ending the process now\n")
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(status)

    threading.Thread(target=run, name="cage_exit_watchdog", daemon=True).start()


def _exit_now(status: int) -> None:
    """Run the ``atexit`` handlers, flush, and end the process with ``status`` at once.

    For the end of :func:`main` after an engine worker was terminated mid-chunk: the
    interpreter's own exit would then wait for the worker pool's manager thread, which can
    block for good (a partial message in the pipe), until :func:`_exit_watchdog` ends it
    half a second later.  ROS and the workers are shut down by then; nothing else waits."""
    import atexit

    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed pipe: nothing left to say
                pass
        os._exit(status)


def _leave_graph() -> None:
    """Destroy the default context now (after ``rclpy.try_shutdown``): its DDS participant
    leaves the graph at once, so that peers drop the node without waiting for it to time out,
    and nothing of ROS is left for the interpreter's exit (see :func:`main`)."""
    try:
        rclpy.get_default_context().destroy()
    except Exception:  # noqa: BLE001 - never initialised, or already gone: nothing to leave
        pass


def _warm_up() -> None:
    try:
        parallel.warm_up()
    except Exception:  # noqa: BLE001 - stopped while starting (a signal right after start-up)
        pass  # the pool starts again on first use, or the process is ending anyway


def main(args=None) -> int:
    """``cage_node``: spin until SIGINT/SIGTERM or shutdown; exit 2 for bad parameters."""
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    executor = None
    warm = None
    status = 0
    try:
        node = CageNode()
        # start the engine's worker processes now, not on the first query
        warm = threading.Thread(target=_warm_up, name="cage_warm_up", daemon=True)
        warm.start()
        executor = make_executor(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f"cage_node: {exc}", file=sys.stderr)
        status = 2
    except Exception:
        # A signal shuts the context down while the executor builds its wait set: rclpy then
        # raises RCLError ("the given context is not valid") instead of returning.  That is
        # the requested shutdown, not a failure.
        if rclpy.ok():
            status = 1
            raise
    finally:
        if node is not None:
            node.stop()  # waiting service calls return at once, computations are abandoned
        if executor is not None:
            executor.shutdown(timeout_sec=0.5)
        if node is not None:  # the monitor, if computing, is abandoned (a daemon thread)
            node.destroy_node(join_timeout=STOP_JOIN_AT_EXIT_S)
        rclpy.try_shutdown()
        _leave_graph()
        if warm is not None:  # a signal right after start-up: let the pool finish starting
            warm.join(timeout=2 * WORKER_GRACE_S)
        terminated = stop_engine_workers()
        # The interpreter's exit runs several full garbage collections over every object
        # left (the hand, grids and caches: 0.4-1.6 s of an idle node's 0.5-1.7 s exit here);
        # nothing is left to clean up that needs them, so they are skipped.
        gc.freeze()
        # a clean exit needs no watchdog when no worker was killed mid-chunk, but costs
        # nothing: the thread ends with the process
        _exit_watchdog(status, EXIT_WATCHDOG_S if terminated else 2 * EXIT_WATCHDOG_S)
        if terminated:
            _exit_now(status)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
