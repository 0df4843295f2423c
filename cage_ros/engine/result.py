"""
The answer of a caging query and its inputs' types (no ROS here).

:class:`Verdict`, :class:`CageResult`, :class:`GridSpec`, :class:`QueryError` and the
defaults (modes, time and memory budgets) that both the nominal evaluation
(:mod:`cage_ros.engine.nominal`) and certified mode (:mod:`cage_ros.engine.certify`) use;
:func:`cage_ros.engine.query.check_cage` sits above both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import enum
import math

import numpy as np

from . import orientations
from .errors import CageError

MODES = ('nominal', 'certified')
#: the mode used when a caller does not choose one
DEFAULT_MODE = 'certified'
#: default time budget of a certified query (seconds): refinement stops past it.  The
#: paper's cases take a few seconds; undecidable-at-this-resolution ones use it all.
DEFAULT_TIME_BUDGET = 20.0
#: default memory budget for one query (bytes)
DEFAULT_MEMORY_BUDGET = 4 * 1024**3
#: what a query needs besides its grids: interpreter, libraries, the orientation graph (bytes)
BASE_MEMORY = 64 * 1024**2


class Verdict(enum.IntEnum):
    """Same values as the constants of ``cage_ros_interfaces/msg/CageVerdict``."""

    UNKNOWN = 0
    CAGED = 1
    ESCAPES = 2
    UNCERTAIN = 3
    IN_COLLISION = 4


class QueryError(CageError, ValueError):
    """A query that cannot be answered (bad pose, grid, budget …); the message says why."""


@dataclass(frozen=True)
class GridSpec:
    """
    How the C-space is discretised.

    voxel_size : voxel edge (metres).
    box_size : edge of the cubic position box (metres); ``None`` = the smallest sound box
        (the hand's bounding box grown by the object's circumradius and one voxel).
    orientations : size of the SO(3) grid, ``72 * 8**k`` (72, 576, 4608, 36864).
    box_center : centre of the box (metres, hand base frame); ``None`` = the centre of the
        hand's bounding box.
    """

    voxel_size: float = 0.001
    box_size: float | None = 0.1
    orientations: int = 576
    box_center: tuple[float, float, float] | None = None

    def validate(self) -> None:
        if not (isinstance(self.voxel_size, (int, float)) and math.isfinite(self.voxel_size)
                and self.voxel_size > 0):
            raise QueryError('voxel_size must be a finite number > 0 (metres), got '
                             f'{self.voxel_size!r}')
        if self.box_size is not None and not (math.isfinite(self.box_size) and self.box_size > 0):
            raise QueryError('box_size must be a finite number > 0 (metres), got '
                             f'{self.box_size!r}')
        if self.orientations not in orientations.VALID_SIZES:
            raise QueryError(f'orientations must be one of {list(orientations.VALID_SIZES)}, '
                             f'got {self.orientations!r}')
        if self.box_center is not None:
            c = np.asarray(self.box_center, dtype=float)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise QueryError('box_center must be 3 finite numbers (metres), got '
                                 f'{self.box_center!r}')


@dataclass
class CageResult:
    """The answer to one caging query.  Units: metres, m³, seconds."""

    verdict: Verdict
    certified: bool
    free_components: int
    caged_volume: float
    orientation_samples: int
    orientations_evaluated: int
    voxel_size: float
    mode: str
    compute_time: float = 0.0
    detail: str = ''
    escape_path: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    box_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    box_size: float = 0.0
    covering_radius: float = 0.0
    caged_voxels: np.ndarray | None = None  # (K, 3) voxel centres of the caged region

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``cage-ros check --json`` schema)."""
        return {
            'verdict': self.verdict.name,
            'certified': bool(self.certified),
            'free_components': int(self.free_components),
            'caged_volume': float(self.caged_volume),
            'orientation_samples': int(self.orientation_samples),
            'orientations_evaluated': int(self.orientations_evaluated),
            'voxel_size': float(self.voxel_size),
            'mode': self.mode,
            'escape_path': [{'position': [float(v) for v in p],
                             'orientation': [float(v) for v in q]}
                            for p, q in self.escape_path],
            'compute_time': float(self.compute_time),
            'detail': self.detail,
            'box_origin': [float(v) for v in self.box_origin],
            'box_size': float(self.box_size),
            'covering_radius': float(self.covering_radius),
        }


__all__ = ['Verdict', 'GridSpec', 'CageResult', 'QueryError', 'MODES', 'DEFAULT_MODE',
           'DEFAULT_TIME_BUDGET', 'DEFAULT_MEMORY_BUDGET', 'BASE_MEMORY']
