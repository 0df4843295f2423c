"""Scene files: one YAML document describing one caging query.

Schema (every key but ``object`` and ``pose`` optional; paths relative to the file)::

    hand: paper                 # or a URDF file
    joints: {finger0_joint1: 0.8727}   # rad (m for prismatic); others keep the defaults
    object: {type: box, dimensions: [0.02, 0.02, 0.02]}
            # box|sphere|cylinder|cone (SolidPrimitive dimensions, metres),
            # or {type: mesh, file: part.stl, scale: 1.0}
    pose: {position: [0.0, 0.0, 0.015], orientation: [0.0, 0.0, 0.0, 1.0]}  # x, y, z, w
    grid: {voxel_size: 0.001, box_size: 0.1, orientations: 576}   # box_size: auto = smallest sound box
    mode: nominal               # or certified

Errors are :class:`SceneError` with a message that names the offending key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from . import objects
from .checker import DEFAULT_MODE, MODES, GridSpec

MAX_SCENE_BYTES = 1_000_000
TOP_KEYS = {"hand", "joints", "object", "pose", "grid", "mode"}


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the key."""


class _NoAliasLoader(yaml.SafeLoader):
    """SafeLoader that refuses anchors/aliases (no 'billion laughs')."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise SceneError(f"YAML aliases are not allowed (alias *{event.anchor} at line "
                             f"{event.start_mark.line + 1})")
        return super().compose_node(parent, index)


def load_yaml_text(text: str, what: str = "scene"):
    """Parse YAML safely (no aliases, no Python objects)."""
    if len(text) > MAX_SCENE_BYTES:
        raise SceneError(f"{what} is larger than {MAX_SCENE_BYTES} bytes")
    try:
        return yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass
    except SceneError:
        raise
    except yaml.YAMLError as exc:
        raise SceneError(f"{what} is not valid YAML: {exc}") from None


@dataclass
class Scene:
    """A parsed scene: everything :func:`cage_ros.checker.check_cage` needs, plus the hand."""

    hand: object  # cage_ros.hand.Hand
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


def load_scene(path: str | Path) -> Scene:
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    if path.stat().st_size > MAX_SCENE_BYTES:
        raise SceneError(f"scene file {path} is larger than {MAX_SCENE_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"cannot read scene file {path}: {exc}") from None
    return parse_scene(load_yaml_text(text, f"scene file {path.name}"), base_dir=path.parent, source=path)


def _numbers(value, count: int, key: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != count:
        raise SceneError(f"'{key}' must be a list of {count} numbers, got {value!r}")
    try:
        arr = np.array([float(v) for v in value])
    except (TypeError, ValueError):
        raise SceneError(f"'{key}' must be a list of {count} numbers, got {value!r}") from None
    if isinstance(value, (list, tuple)) and any(isinstance(v, bool) for v in value):
        raise SceneError(f"'{key}' must hold numbers, not booleans")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"'{key}' must be finite, got {value!r}")
    return arr


def _number(value, key: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"'{key}' must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0):
        raise SceneError(f"'{key}' must be a finite number{' > 0' if positive else ''}, got {value!r}")
    return v


def _mapping(value, key: str, allowed: set[str]) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"'{key}' must be a mapping, got {type(value).__name__}")
    unknown = sorted(str(k) for k in value if k not in allowed)
    if unknown:
        raise SceneError(f"unknown key(s) in '{key}': {', '.join(unknown)} "
                         f"(allowed: {', '.join(sorted(allowed))})")
    return value


def parse_object(spec, base_dir: Path | None = None, key: str = "object") -> objects.ObjectShape:
    spec = _mapping(spec, key, {"type", "dimensions", "file", "scale"})
    kind = spec.get("type")
    if kind is None:
        raise SceneError(f"'{key}.type' is missing (box, sphere, cylinder, cone or mesh)")
    try:
        if kind == "mesh":
            if "file" not in spec:
                raise SceneError(f"'{key}.file' is missing for a mesh object")
            f = Path(str(spec["file"]))
            if base_dir is not None and not f.is_absolute():
                f = base_dir / f
            scale = _number(spec.get("scale", 1.0), f"{key}.scale")
            return objects.mesh(f, scale=scale)
        if "dimensions" not in spec:
            raise SceneError(f"'{key}.dimensions' is missing")
        dims = spec["dimensions"]
        if not isinstance(dims, (list, tuple)):
            raise SceneError(f"'{key}.dimensions' must be a list of numbers (metres), got {dims!r}")
        return objects.from_name(str(kind), dims)
    except objects.ShapeError as exc:
        raise SceneError(f"'{key}': {exc}") from None


def parse_grid(spec) -> GridSpec:
    spec = _mapping(spec or {}, "grid", {"voxel_size", "box_size", "orientations", "box_center"})
    g = GridSpec()
    voxel = _number(spec.get("voxel_size", g.voxel_size), "grid.voxel_size")
    box = spec.get("box_size", g.box_size)
    box = None if box in (None, "auto") else _number(box, "grid.box_size")
    n = spec.get("orientations", g.orientations)
    from .orientations import VALID_SIZES

    if isinstance(n, bool) or not isinstance(n, int) or n not in VALID_SIZES:
        raise SceneError(f"'grid.orientations' must be one of {list(VALID_SIZES)}, got {n!r}")
    center = spec.get("box_center")
    center = None if center is None else tuple(_numbers(center, 3, "grid.box_center"))
    if box is not None and box / voxel > 2000:
        raise SceneError(f"'grid': {box} m / {voxel} m is more than 2000 voxels a side")
    return GridSpec(voxel_size=voxel, box_size=box, orientations=n, box_center=center)


def parse_scene(data, base_dir: Path | None = None, source: Path | None = None) -> Scene:
    from .hand import Hand, HandError

    if not isinstance(data, dict):
        raise SceneError("a scene must be a YAML mapping with at least 'object' and 'pose'")
    unknown = sorted(str(k) for k in data if k not in TOP_KEYS)
    if unknown:
        raise SceneError(f"unknown key(s): {', '.join(unknown)} (allowed: {', '.join(sorted(TOP_KEYS))})")
    for key in ("object", "pose"):
        if key not in data:
            raise SceneError(f"'{key}' is missing")
    hand_spec = data.get("hand", "paper")
    if not isinstance(hand_spec, str) or not hand_spec:
        raise SceneError(f"'hand' must be 'paper' or a URDF file path, got {hand_spec!r}")
    try:
        if hand_spec == "paper":
            hand = Hand.paper()
        else:
            p = Path(hand_spec)
            if base_dir is not None and not p.is_absolute():
                p = base_dir / p
            if not p.is_file():
                raise SceneError(f"'hand': URDF file not found: {p}")
            hand = Hand.from_urdf(p)
    except HandError as exc:
        raise SceneError(f"'hand': {exc}") from None
    joints_raw = data.get("joints") or {}
    if not isinstance(joints_raw, dict):
        raise SceneError(f"'joints' must be a mapping of joint name to position, got {joints_raw!r}")
    joints = {}
    for name, value in joints_raw.items():
        joints[str(name)] = _number(value, f"joints.{name}", positive=False)
    unknown_joints = sorted(set(joints) - set(hand.joint_names))
    if unknown_joints:
        raise SceneError(f"'joints': unknown joint(s) for hand {hand.name!r}: {', '.join(unknown_joints)}")
    obj = parse_object(data["object"], base_dir)
    pose = _mapping(data["pose"], "pose", {"position", "orientation"})
    if "position" not in pose:
        raise SceneError("'pose.position' is missing")
    position = _numbers(pose["position"], 3, "pose.position")
    orientation = _numbers(pose.get("orientation", [0.0, 0.0, 0.0, 1.0]), 4, "pose.orientation")
    norm = float(np.linalg.norm(orientation))
    if abs(norm - 1.0) > 1e-3:
        raise SceneError(f"'pose.orientation' must be a unit quaternion (x, y, z, w); norm is {norm:.6g}")
    grid = parse_grid(data.get("grid"))
    mode = data.get("mode", DEFAULT_MODE)
    if mode not in MODES:
        raise SceneError(f"'mode' must be one of {', '.join(MODES)}, got {mode!r}")
    return Scene(hand, joints, obj, position, orientation / norm, grid, mode, source, data)

