"""
Scene files: one YAML document describing one caging query.

Schema (every key but ``object`` and ``pose`` optional; paths relative to the file)::

    hand: paper                 # or a URDF file, or a xacro file (.xacro, .urdf.xacro)
    xacro_args: {hand_type: right}   # arguments of a xacro hand (name: value)
    packages: {my_hand_description: ../my_hand_description}   # where package://NAME/ and
                                # $(find NAME) point (before the ament index, ROS_PACKAGE_PATH)
    joints: {finger0_joint1: 0.8727}   # rad (m for prismatic); others keep the defaults
    joint_names: {renames: {q0: finger0_joint1}, renames_file: names.yaml,
                  strip_prefix: right_hand_, add_prefix: ''}   # the joints' names -> the hand's
                                # (cage_ros.model.joint_names: a name in renames becomes its
                                # target, the others go through the prefix rule)
    object: {type: box, dimensions: [0.02, 0.02, 0.02]}
            # box|sphere|cylinder|cone (SolidPrimitive dimensions, metres),
            # or {type: mesh, file: part.stl, scale: 1.0}
    pose: {position: [0.0, 0.0, 0.015], orientation: [0.0, 0.0, 0.0, 1.0]}  # x, y, z, w
    grid: {voxel_size: 0.001, box_size: 0.1, orientations: 576}
                                # box_size: auto = smallest sound box
    mode: nominal               # or certified

Errors are :class:`SceneError` with a message that names the offending key.

File safety: a scene file is read only if it is a regular file of at most
:data:`MAX_SCENE_BYTES`; YAML anchors/aliases ("billion laughs"), tags that are not plain
YAML data and nesting deeper than :data:`MAX_YAML_DEPTH` are refused before anything is
built.  Every message is one line and quotes at most a short excerpt of the input.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path

import numpy as np

from . import safe_yaml
from .safe_yaml import _show, MAX_YAML_DEPTH, YamlError  # noqa: F401 - MAX_YAML_DEPTH: documented
from ..engine import objects
from ..engine.result import DEFAULT_MODE, GridSpec, MODES

MAX_SCENE_BYTES = 1_000_000
TOP_KEYS = {'hand', 'joints', 'joint_names', 'object', 'pose', 'grid', 'mode', 'packages',
            'xacro_args'}


class SceneError(YamlError):
    """
    A scene file that cannot be used.

    The message names the key, on one line (a :class:`~cage_ros.model.safe_yaml.YamlError`, so also
    a ``CageError`` and a ``ValueError``).
    """


def load_yaml_text(text: str, what: str = 'scene', max_bytes: int = MAX_SCENE_BYTES):
    """Parse YAML safely (:func:`cage_ros.model.safe_yaml.load_yaml_text`); :class:`SceneError`."""
    return safe_yaml.load_yaml_text(text, what, max_bytes, error=SceneError)


@dataclass
class Scene:
    """A parsed scene: everything :func:`cage_ros.engine.query.check_cage` needs, plus the hand."""

    hand: object  # cage_ros.model.hand.Hand
    joints: dict[str, float]
    obj: objects.ObjectShape
    position: np.ndarray
    orientation: np.ndarray
    grid: GridSpec
    mode: str
    source: Path | None = None
    raw: dict = field(default_factory=dict)

    def geometry(self):
        return self.hand.geometry(self.joints)


def _is_file(path: Path) -> bool:
    """``path.is_file()`` that says False, never raises, for impossible names (too long, NUL)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def read_yaml_file(path: str | Path, what: str = 'scene file', max_bytes: int = MAX_SCENE_BYTES):
    """
    Read a small YAML file safely; raises :class:`SceneError`.

    Read a small YAML file safely (:func:`cage_ros.model.safe_yaml.read_yaml_file`: a
    regular file of at most ``max_bytes``, UTF-8, no aliases or tags); :class:`SceneError`.
    """
    return safe_yaml.read_yaml_file(path, what, max_bytes, error=SceneError)


def load_scene(path: str | Path, description=None) -> Scene:
    """
    Read and check a scene file (see the module docstring); raises :class:`SceneError`.

    ``description``: a :class:`cage_ros.model.description.DescriptionOptions` from the command line
    (``--package``, ``--xacro-arg``), which win over the file's ``packages`` / ``xacro_args``.
    """
    path = Path(path)
    return parse_scene(read_yaml_file(path), base_dir=path.parent, source=path,
                       description=description)


def _hint(value) -> str:
    """' (write 1.0e-3: …)' when a string looks like a number YAML 1.1 does not read as one."""
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ''
        return ' (YAML reads it as text: write exponents with a dot, e.g. 1.0e-3)'
    return ''


def _numbers(value, count: int, key: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != count:
        raise SceneError(f"'{key}' must be a list of {count} numbers, got {_show(value)}")
    if any(isinstance(v, bool) for v in value):
        raise SceneError(f"'{key}' must hold numbers, not booleans")
    bad = next((v for v in value if not isinstance(v, (int, float))), None)
    if bad is not None:
        raise SceneError(f"'{key}' must be a list of {count} numbers, got "
                         f'{_show(value)}{_hint(bad)}')
    try:
        arr = np.array([float(v) for v in value])
    except OverflowError:
        arr = np.array([math.inf])
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"'{key}' must be finite, got {_show(value)}")
    return arr


def _number(value, key: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"'{_cut(key)}' must be a number, got {_show(value)}{_hint(value)}")
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v) or (positive and v <= 0):
        raise SceneError(f"'{_cut(key)}' must be a finite number{' > 0' if positive else ''}, "
                         f'got {_show(value)}')
    return v


def _cut(text: str, limit: int = 60) -> str:
    text = str(text)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _mapping(value, key: str, allowed: set[str]) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"'{key}' must be a mapping, got {type(value).__name__}")
    unknown = sorted(_cut(k) for k in value if not isinstance(k, str) or k not in allowed)
    if unknown:
        shown = ', '.join(unknown[:8]) + (
            f', … ({len(unknown)} in all)' if len(unknown) > 8 else ''
        )
        raise SceneError(f"unknown key(s) in '{key}': {shown} "
                         f"(allowed: {', '.join(sorted(allowed))})")
    return value


def parse_object(spec, base_dir: Path | None = None, key: str = 'object') -> objects.ObjectShape:
    spec = _mapping(spec, key, {'type', 'dimensions', 'file', 'scale'})
    kind = spec.get('type')
    if kind is None:
        raise SceneError(f"'{key}.type' is missing (box, sphere, cylinder, cone or mesh)")
    try:
        if kind == 'mesh':
            if 'file' not in spec:
                raise SceneError(f"'{key}.file' is missing for a mesh object")
            if not isinstance(spec['file'], str) or not spec['file']:
                raise SceneError(f"'{key}.file' must be a file name, got {_show(spec['file'])}")
            f = Path(spec['file'])
            if base_dir is not None and not f.is_absolute():
                f = base_dir / f
            scale = _number(spec.get('scale', 1.0), f'{key}.scale')
            return objects.mesh(f, scale=scale)
        if not isinstance(kind, str):
            raise SceneError(f"'{key}.type' must be box, sphere, cylinder, cone or mesh, got "
                             f'{_show(kind)}')
        if 'dimensions' not in spec:
            raise SceneError(f"'{key}.dimensions' is missing")
        dims = spec['dimensions']
        if not isinstance(dims, (list, tuple)):
            raise SceneError(f"'{key}.dimensions' must be a list of numbers (metres), got "
                             f'{_show(dims)}')
        return objects.from_name(str(kind), dims)
    except objects.ShapeError as exc:
        raise SceneError(f"'{key}': {exc}") from None


def parse_grid(spec) -> GridSpec:
    spec = _mapping(spec or {}, 'grid', {'voxel_size', 'box_size', 'orientations', 'box_center'})
    g = GridSpec()
    voxel = _number(spec.get('voxel_size', g.voxel_size), 'grid.voxel_size')
    box = spec.get('box_size', g.box_size)
    box = None if box in (None, 'auto') else _number(box, 'grid.box_size')
    n = spec.get('orientations', g.orientations)
    from ..engine.orientations import VALID_SIZES

    if isinstance(n, bool) or not isinstance(n, int) or n not in VALID_SIZES:
        raise SceneError(f"'grid.orientations' must be one of {list(VALID_SIZES)}, got {_show(n)}")
    center = spec.get('box_center')
    center = None if center is None else tuple(_numbers(center, 3, 'grid.box_center'))
    if box is not None and box / voxel > 2000:
        raise SceneError(f"'grid': {box} m / {voxel} m is more than 2000 voxels a side")
    return GridSpec(voxel_size=voxel, box_size=box, orientations=n, box_center=center)


def _mapped_joints(joints_raw: dict, spec, base_dir: Path | None) -> dict:
    """``joints`` with its names through the scene's ``joint_names`` mapping (none: as is)."""
    from .joint_names import build_map, JointNameError

    if spec is None:
        return joints_raw
    spec = _mapping(spec, 'joint_names', {'renames', 'renames_file', 'strip_prefix', 'add_prefix'})
    file = spec.get('renames_file')
    if file is not None:
        if not isinstance(file, str) or not file:
            raise SceneError(f"'joint_names.renames_file' must be a file name, got {_show(file)}")
        file = Path(file)
        if base_dir is not None and not file.is_absolute():
            file = base_dir / file
    try:
        names = build_map(rename_file=file, table=spec.get('renames') or {},
                          strip_prefix=spec.get('strip_prefix', ''),
                          add_prefix=spec.get('add_prefix', ''))
        keys = [k for k in joints_raw if isinstance(k, str)]
        mapped = dict(zip(keys, names.apply(keys)))
    except JointNameError as exc:
        raise SceneError(f"'joint_names': {exc}") from None
    return {mapped.get(k, k) if isinstance(k, str) else k: v for k, v in joints_raw.items()}


def load_hand_spec(hand_spec, base_dir: Path | None = None, packages=None, xacro_args=None,
                   description=None):
    """
    Return the :class:`cage_ros.model.hand.Hand` a scene's ``hand`` value names.

    ``paper``, a URDF or a xacro file (relative to ``base_dir``), with the scene's ``packages`` and
    ``xacro_args`` and the command line's ``description`` options
    (:func:`cage_ros.model.description.scene_hand`); raises :class:`SceneError`.
    """
    from .description import DescriptionError, scene_hand
    from .hand import HandError

    if not isinstance(hand_spec, str) or not hand_spec:
        raise SceneError(f"'hand' must be 'paper' or a URDF file path, got {_show(hand_spec)}")
    if hand_spec != 'paper':
        p = Path(hand_spec)
        if base_dir is not None and not p.is_absolute():
            p = base_dir / p
        if not _is_file(p):
            raise SceneError(f"'hand': URDF file not found: {_show(str(p), 200)[1:-1]}")
    try:
        return scene_hand(hand_spec, packages, xacro_args, base_dir, description)
    except HandError as exc:
        raise SceneError(f"'hand': {exc}") from None
    except DescriptionError as exc:  # its message names the key
        raise SceneError(str(exc)) from None


def parse_scene(data, base_dir: Path | None = None, source: Path | None = None,
                load_hand=load_hand_spec, description=None) -> Scene:
    """
    Check a scene mapping (see the module docstring) and build it; raises :class:`SceneError`.

    ``load_hand(hand_value, base_dir, **options)`` builds the hand (default
    :func:`load_hand_spec`; a batch passes a cached one, so that many scenes share one hand);
    ``options`` are the scene's ``packages`` / ``xacro_args`` and ``description`` (the
    command line's ``--package`` / ``--xacro-arg``), when given.
    """
    if not isinstance(data, dict):
        raise SceneError("a scene must be a YAML mapping with at least 'object' and 'pose'")
    unknown = sorted(_cut(k) for k in data if not isinstance(k, str) or k not in TOP_KEYS)
    if unknown:
        shown = ', '.join(unknown[:8]) + (
            f', … ({len(unknown)} in all)' if len(unknown) > 8 else ''
        )
        raise SceneError(f"unknown key(s): {shown} (allowed: {', '.join(sorted(TOP_KEYS))})")
    for key in ('object', 'pose'):
        if key not in data:
            raise SceneError(f"'{key}' is missing")
    hand_options = {k: data[k] for k in ('packages', 'xacro_args') if data.get(k) is not None}
    if description is not None:
        hand_options['description'] = description
    hand = load_hand(data.get('hand', 'paper'), base_dir, **hand_options)
    joints_raw = data.get('joints') or {}
    if not isinstance(joints_raw, dict):
        raise SceneError("'joints' must be a mapping of joint name to position, got "
                         f'{_show(joints_raw)}')
    joints_raw = _mapped_joints(joints_raw, data.get('joint_names'), base_dir)
    known = set(hand.joint_names)
    unknown_joints = sorted(
        _cut(n) for n in joints_raw if not isinstance(n, str) or n not in known
    )
    if unknown_joints:
        from .joint_names import unknown_names_message

        raise SceneError(f"'joints': unknown joint(s) for hand {_show(hand.name)}: "
                         f'{unknown_names_message(unknown_joints, hand.joint_names, limit=8)}')
    joints = {}
    for name, value in joints_raw.items():
        joints[name] = _number(value, f'joints.{name}', positive=False)
    obj = parse_object(data['object'], base_dir)
    pose = _mapping(data['pose'], 'pose', {'position', 'orientation'})
    if 'position' not in pose:
        raise SceneError("'pose.position' is missing")
    position = _numbers(pose['position'], 3, 'pose.position')
    orientation = _numbers(pose.get('orientation', [0.0, 0.0, 0.0, 1.0]), 4, 'pose.orientation')
    norm = float(np.linalg.norm(orientation))
    if abs(norm - 1.0) > 1e-3:
        raise SceneError("'pose.orientation' must be a unit quaternion (x, y, z, w); norm is "
                         f'{norm:.6g}')
    grid = parse_grid(data.get('grid'))
    mode = data.get('mode', DEFAULT_MODE)
    if not isinstance(mode, str) or mode not in MODES:
        raise SceneError(f"'mode' must be one of {', '.join(MODES)}, got {_show(mode)}")
    return Scene(hand, joints, obj, position, orientation / norm, grid, mode, source, data)
