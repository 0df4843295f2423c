"""
The node's parameters and the configuration built from them (ROS-free).

:data:`PARAMETERS` is the declarative table (name, default, type, description, unit,
range) that the node declares (:mod:`cage_ros.ros.node` turns each entry into a
``ParameterDescriptor``) and the README lists; :func:`build_config` checks a full set of
values and builds the immutable, typed :class:`NodeConfig` the monitor computes with —
or refuses with a :class:`ConfigError` that names the parameter.
"""

from __future__ import annotations

from dataclasses import dataclass
import os

import numpy as np

from .intake import prismatic_joints, shown
from ..engine import objects, orientations
from ..engine.errors import CageError
from ..engine.objects import ShapeError
from ..engine.query import format_bytes, normalize_quaternion, plan_query
from ..engine.result import DEFAULT_MEMORY_BUDGET, DEFAULT_MODE, GridSpec, MODES, QueryError
from ..model import description, joint_names
from ..model.hand import Hand, HandError

OBJECT_TYPES = ('box', 'sphere', 'cylinder', 'cone', 'mesh')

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
    type: str  # noqa: A003 - 'string', 'double', 'integer', 'bool' or 'double_array'
    description: str
    unit: str = ''
    read_only: bool = False
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    constraints: str = ''


_S, _D, _I, _B, _DA = 'string', 'double', 'integer', 'bool', 'double_array'

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('hand', 'paper', _S,
              "The hand: 'paper' (the built-in eight-finger hand), a URDF file path, or the URDF "
              'XML text itself (as published on robot_description).'),
    ParamSpec('robot_description', '', _S,
              'The hand as URDF XML text (what robot_state_publisher publishes); when not empty '
              'it is '
              'used instead of hand. With subscribe_robot_description, each description received '
              'on '
              'the robot_description topic is set here (a bad one is refused, the old hand '
              'kept).'),
    ParamSpec('subscribe_robot_description', False, _B,
              'Take the hand from the robot_description topic (std_msgs/String, reliable, '
              'transient '
              'local, as robot_state_publisher publishes it); until one arrives, '
              'robot_description or '
              'hand is used.', read_only=True),
    ParamSpec('packages', '', _S,
              'Folders of ROS packages for package://NAME/ meshes and $(find NAME): NAME=DIR '
              'items '
              'separated by spaces or commas; they come before the ament index '
              '(AMENT_PREFIX_PATH) and '
              'ROS_PACKAGE_PATH.', constraints='NAME=DIR items'),
    ParamSpec('xacro_args', '', _S,
              'Arguments of a xacro hand file (.xacro, .urdf.xacro): name:=value items separated '
              'by '
              'spaces.', constraints='name:=value items'),
    ParamSpec('base_frame', '', _S,
              "Frame of the hand's geometry, verdicts and markers, and the only frame accepted "
              'for '
              "object poses; empty: the URDF's root link."),
    ParamSpec('object_type', 'box', _S,
              'The monitored object: box, sphere, cylinder, cone (shape_msgs/SolidPrimitive) or '
              'mesh.',
              constraints='one of: ' + ', '.join(OBJECT_TYPES)),
    ParamSpec('object_dimensions', [0.02, 0.02, 0.02], _DA,
              'SolidPrimitive dimensions: box [x, y, z], sphere [radius], cylinder and cone '
              '[height, radius].', unit='m'),
    ParamSpec('object_mesh', '', _S,
              'Mesh file (STL, OBJ, PLY) of the object, used when object_type is mesh.'),
    ParamSpec('object_mesh_scale', 1.0, _D,
              "Factor from the mesh file's units to metres (0.001 for millimetres).",
              float_range=(1e-6, 1000.0)),
    ParamSpec('object_position', [0.0, 0.0, 0.015], _DA,
              "Initial position of the monitored object's reference point in base_frame; "
              '~/object_pose moves it.', unit='m'),
    ParamSpec('object_orientation', [0.0, 0.0, 0.0, 1.0], _DA,
              'Initial orientation of the monitored object: a unit quaternion (x, y, z, w).'),
    ParamSpec('transform_timeout', 0.1, _D,
              'How long to wait for the tf2 transform of a pose given in another frame than '
              'base_frame (only with tf2_ros; without it such poses are refused).', unit='s',
              float_range=(0.0, 10.0)),
    ParamSpec('voxel_size', 0.001, _D, 'Edge of the position voxels.', unit='m',
              float_range=(1e-5, 1.0)),
    ParamSpec('box_size', 0.1, _D,
              'Edge of the cubic position box centred on the hand; 0: the smallest sound box '
              "(the hand's bounds grown by the object's circumradius).", unit='m',
              float_range=(0.0, 10.0)),
    ParamSpec('orientation_samples', 576, _I,
              'Number of orientation samples (unit quaternions, q and -q counted once).',
              constraints='one of: ' + ', '.join(str(n) for n in orientations.VALID_SIZES)),
    ParamSpec('mode', DEFAULT_MODE, _S,
              "The monitor's test: nominal (the paper's method, not certified) or certified.",
              constraints='one of: ' + ', '.join(MODES)),
    ParamSpec('joint_tolerance', 0.001, _D,
              'Recompute only when some joint moved more than this since the last computation.',
              unit='rad (m for prismatic joints)', float_range=(0.0, 10.0)),
    ParamSpec('pose_tolerance', 0.0001, _D,
              'Recompute only when some point of the object moved more than this since the last '
              'computation.', unit='m', float_range=(0.0, 10.0)),
    ParamSpec('joint_renames', '', _S,
              'Rename table for the names on joint_states, applied before the state reaches the '
              'monitor: FROM:=TO items separated by spaces or commas (q0:=finger0_joint1 '
              "q1:=finger0_joint2); they override joint_renames_file's entries.",
              constraints='FROM:=TO items; two names may not rename to the same joint'),
    ParamSpec('joint_renames_file', '', _S,
              "YAML file of renames for the names on joint_states, one 'recorded_name: "
              "hand_joint_name' per line; empty: none."),
    ParamSpec('joint_strip_prefix', '', _S,
              'Names on joint_states that start with this prefix lose it (then get '
              'joint_add_prefix); names in the rename table are left alone.'),
    ParamSpec('joint_add_prefix', '', _S,
              'Prefix put before the names on joint_states (those that had joint_strip_prefix, '
              'or all of them when it is empty); names in the rename table are left alone.'),
    ParamSpec('require_all_joints', True, _B,
              'Compute only once every joint of the hand has been received on joint_states; '
              'false: joints not received yet take their URDF defaults.'),
    ParamSpec('joint_limit_tolerance', 0.05, _D,
              "joint_states: a revolute joint's position at most this far outside its URDF limits "
              'is clamped into them (encoder noise); further out, the whole message is refused.',
              unit='rad', float_range=(0.0, 100.0)),
    ParamSpec('prismatic_limit_tolerance', 0.005, _D,
              'joint_states: as joint_limit_tolerance, for prismatic joints.', unit='m',
              float_range=(0.0, 10.0)),
    ParamSpec('memory_budget', DEFAULT_MEMORY_BUDGET, _I,
              'Most memory one computation may need; larger grids are refused, saying how much '
              'they need.', unit='bytes', int_range=(1 << 20, 1 << 40)),
    ParamSpec('time_budget', MONITOR_TIME_BUDGET, _D,
              'Certified mode: the most time one answer may take (service calls, and the '
              "monitor's "
              'refinement of an UNCERTAIN quick answer); refinement stops there and the answer is '
              'UNCERTAIN if nothing was proved.', unit='s', float_range=(0.1, 3600.0)),
    ParamSpec('quick_time_budget', MONITOR_QUICK_BUDGET, _D,
              "Certified mode: time budget of the monitor's first answer for a new state; when "
              'that '
              'answer is UNCERTAIN and no newer state has arrived, the monitor computes again '
              'with '
              'time_budget and publishes the refined verdict (same stamp). 0 (or >= time_budget): '
              'one answer per state, with time_budget.', unit='s', float_range=(0.0, 3600.0)),
    ParamSpec('publish_markers', True, _B,
              'Publish ~/markers (visualization_msgs/MarkerArray) for RViz.'),
    ParamSpec('max_marker_voxels', 20000, _I,
              'Most voxels of the caged region drawn in ~/markers (evenly subsampled beyond).',
              int_range=(0, 1_000_000)),
    ParamSpec('diagnostics_period', 1.0, _D, 'Period of /diagnostics.', unit='s',
              read_only=True, float_range=(0.05, 60.0)),
    ParamSpec('max_concurrent_queries', 2, _I, '~/check_cage computations that run at once.',
              read_only=True, int_range=(1, 16)),
    ParamSpec('max_queued_queries', 8, _I,
              '~/check_cage calls accepted at once (running or waiting); more are refused as '
              'busy.',
              read_only=True, int_range=(1, 64)),
)
PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)
#: the parameters that define the monitored object (an object taken from ~/object or
#: ~/object_mesh stays until one of them changes)
OBJECT_PARAMETERS = ('object_type', 'object_dimensions', 'object_mesh', 'object_mesh_scale')
#: the parameters that define the hand (cage_ros.model.description.hand_from_parameters, in order)
HAND_PARAMETERS = ('hand', 'robot_description', 'packages', 'xacro_args')


class ConfigError(CageError, ValueError):
    """A parameter set that cannot be used; the message names the parameter."""


@dataclass(frozen=True)
class NodeConfig:
    """
    Everything the monitor computes with, built from the parameters by :func:`build_config`.

    (immutable). ``values`` holds the raw parameter values (to rebuild from); the typed fields
    below are what the code reads.
    """

    values: dict
    hand: Hand
    base_frame: str  # the base_frame parameter, or the URDF's root link when it is empty
    obj: objects.ObjectShape
    obj_key: tuple  # identifies the object's geometry (for caches); ('topic', ...) from a topic
    position: np.ndarray  # object_position (m)
    orientation: np.ndarray  # object_orientation, normalised (x, y, z, w)
    grid: GridSpec
    mode: str
    limits: dict  # the hand's joint limits, (lower, upper) by joint name
    #: joint_states: how far (rad or m) outside its limits each joint is still clamped
    limit_tolerance: dict | None = None
    version: int = 0
    names: joint_names.JointNameMap = joint_names.IDENTITY  # joint_states names -> the hand's
    # the parameters read as they are (see PARAMETERS for units and ranges)
    joint_tolerance: float = 0.001
    pose_tolerance: float = 0.0001
    require_all_joints: bool = True
    memory_budget: int = DEFAULT_MEMORY_BUDGET
    time_budget: float = MONITOR_TIME_BUDGET
    quick_time_budget: float = MONITOR_QUICK_BUDGET
    transform_timeout: float = 0.1
    publish_markers: bool = True
    max_marker_voxels: int = 20000
    diagnostics_period: float = 1.0
    max_concurrent_queries: int = 2
    max_queued_queries: int = 8
    subscribe_robot_description: bool = False


#: the NodeConfig fields that are parameter values converted to their type
_TYPED = {'joint_tolerance': float, 'pose_tolerance': float, 'require_all_joints': bool,
          'memory_budget': int, 'time_budget': float, 'quick_time_budget': float,
          'transform_timeout': float, 'publish_markers': bool, 'max_marker_voxels': int,
          'diagnostics_period': float, 'max_concurrent_queries': int, 'max_queued_queries': int,
          'subscribe_robot_description': bool}


def _finite_list(values, count: int, name: str, unit: str) -> np.ndarray:
    arr = np.asarray(list(values), dtype=float)
    if arr.shape != (count,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f'{name} must be {count} finite numbers ({unit}), got {list(values)}')
    return arr


def build_config(values: dict, previous: NodeConfig | None = None,
                 object_override: tuple | None = None) -> NodeConfig:
    """
    Return a :class:`NodeConfig` from parameter values; reuses the hand and object of ``previous``.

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
        raise ConfigError(f'hand: {hand.name!r} has no actuated joints to monitor')
    base_frame = str(v['base_frame']).strip() or hand.base_frame
    if any(c.isspace() or not c.isprintable() for c in base_frame):
        raise ConfigError(f'base_frame must not contain white space or control characters, '
                          f'got {shown(base_frame)}')

    kind = str(v['object_type']).strip()
    if kind not in OBJECT_TYPES:
        raise ConfigError(f"object_type must be one of {', '.join(OBJECT_TYPES)}, got {kind!r}")
    if (object_override is None and previous is not None and previous.obj_key[0] == 'topic'
            and all(previous.values[k] == v[k] for k in OBJECT_PARAMETERS)):
        object_override = (previous.obj, previous.obj_key)
    if object_override is not None:
        obj, key = object_override
    elif kind == 'mesh':
        path = str(v['object_mesh'])
        if not path:
            raise ConfigError('object_type is mesh but object_mesh (the file) is empty')
        try:
            mtime = _mtime(path)
            key = ('mesh', path, float(v['object_mesh_scale']), mtime)
            obj = (previous.obj if previous is not None and previous.obj_key == key
                   else objects.mesh(path, float(v['object_mesh_scale'])))
        except (ShapeError, OSError, ValueError) as exc:
            raise ConfigError(f'object_mesh: {exc}') from None
    else:
        dims = tuple(float(d) for d in v['object_dimensions'])
        key = ('primitive', kind, dims)
        try:
            obj = objects.from_name(kind, dims)
        except ShapeError as exc:
            raise ConfigError(f'object_dimensions: {exc}') from None

    position = _finite_list(v['object_position'], 3, 'object_position', 'm')
    try:
        orientation = normalize_quaternion(
            _finite_list(v['object_orientation'], 4, 'object_orientation', 'x, y, z, w'),
            'object_orientation')
    except QueryError as exc:
        raise ConfigError(str(exc)) from None

    n = int(v['orientation_samples'])
    if n not in orientations.VALID_SIZES:
        raise ConfigError(f'orientation_samples must be one of '
                          f"{', '.join(map(str, orientations.VALID_SIZES))}, got {n}")
    box = float(v['box_size'])
    grid = GridSpec(voxel_size=float(v['voxel_size']), box_size=box if box > 0 else None,
                    orientations=n)
    try:
        grid.validate()
    except QueryError as exc:
        raise ConfigError(str(exc)) from None
    mode = str(v['mode']).strip()
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    try:
        names = joint_names.build_map(joint_names.split_items(v['joint_renames']),
                                      v['joint_renames_file'] or None, v['joint_strip_prefix'],
                                      v['joint_add_prefix'])
    except joint_names.JointNameError as exc:
        raise ConfigError(f'joint_renames/joint_renames_file/joint_strip_prefix/joint_add_prefix: '
                          f'{exc}') from None

    # The grid must fit the memory budget, estimated as the engine does for a query at the
    # URDF's default posture (the position box cropped to where the hand can matter, the
    # orientations reduced by the object's symmetry).
    try:
        plan = plan_query(hand.geometry(), obj, position, grid)
    except (ValueError, MemoryError) as exc:
        raise ConfigError('voxel_size/box_size/initial pose: cannot build the position grid: '
                          f'{exc}') from None
    budget = int(v['memory_budget'])
    if plan.memory > budget:
        shape = 'x'.join(str(k) for k in plan.region.shape)
        raise ConfigError(
            f'voxel_size {grid.voxel_size:g} m with {n} orientations needs about '
            f'{format_bytes(plan.memory)} ({shape} voxels x {len(plan.reduced.quaternions)} '
            f'orientations), more than memory_budget {format_bytes(budget)}')
    return NodeConfig(values=v, hand=hand, base_frame=base_frame, obj=obj, obj_key=key,
                      position=position, orientation=orientation, grid=grid, mode=mode,
                      limits=hand.limits(), limit_tolerance=_limit_tolerance(hand, v),
                      version=0 if previous is None else previous.version + 1, names=names,
                      **{k: kind(v[k]) for k, kind in _TYPED.items()})


def _limit_tolerance(hand: Hand, values: dict) -> dict:
    """
    Return how far outside its limits each joint's position is still clamped.

    Joint → how far (rad, or m for prismatic joints) outside its limits a joint_states
    position is still clamped (the two tolerance parameters).
    """
    prismatic = prismatic_joints(hand.urdf_xml, hand.joint_names)
    rad, metres = (
        float(values['joint_limit_tolerance']),
        float(values['prismatic_limit_tolerance']),
    )
    return {j: metres if j in prismatic else rad for j in hand.joint_names}


def _mtime(path: str) -> float:
    return os.stat(path).st_mtime


#: the voxel_size parameter's range, which a request's voxel_size must also respect
VOXEL_RANGE = next(p.float_range for p in PARAMETERS if p.name == 'voxel_size')
