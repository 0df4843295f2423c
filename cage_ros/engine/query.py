"""
The caging check that ties the engine together (no ROS here).

``check_cage(hand, obj, position, orientation)`` discretises the object's C-space
(position voxels × an orientation grid reduced by the object's symmetry), rasterises the
C-obstacle per orientation, labels the free voxels, links components of neighbouring
orientations and decides:

* ``IN_COLLISION`` — the object's start pose overlaps the hand (exact test);
* ``ESCAPES`` — the object's component is linked to the box boundary ("infinity");
* ``CAGED`` — it is not;
* ``UNCERTAIN`` — the discretisation cannot place the start pose in one component.

``mode='nominal'`` is the paper's method (each cell classified by its centre); its verdicts
carry ``certified=False``.  ``mode='certified'`` (see :mod:`cage_ros.engine.certify`) proves its
CAGED / ESCAPES answers.
"""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Callable

import numpy as np

from . import orientations
from .cobstacle import point_in_collision, VoxelGrid
from .geometry import HandGeometry
from .nominal import classify, evaluate_all, sound_box_note
from .objects import ObjectShape
from .result import (
    BASE_MEMORY,
    CageResult,
    DEFAULT_MEMORY_BUDGET,
    DEFAULT_MODE,
    DEFAULT_TIME_BUDGET,
    GridSpec,
    MODES,
    QueryError,
    Verdict,
)
from .rotations import quat_to_matrix


def normalize_quaternion(q, what: str = 'orientation') -> np.ndarray:
    """``q`` (x, y, z, w) as a unit quaternion; refuses NaN, zero and far-from-unit input."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise QueryError(f'{what} must be 4 finite numbers (x, y, z, w), got {q.tolist()}')
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise QueryError(f'{what} quaternion is not unit length (norm {n:.6g}); '
                         'send a normalised (x, y, z, w)')
    return q / n


def make_voxel_grid(hand: HandGeometry, obj: ObjectShape, spec: GridSpec) -> VoxelGrid:
    """Return the position grid of a query: the spec's box, or the smallest sound box."""
    lo, hi = hand.bounds()
    if spec.box_size is None:
        margin = obj.circumradius + spec.voxel_size
        size = float(np.max(hi - lo) + 2 * margin)
        center = (lo + hi) / 2 if spec.box_center is None else np.asarray(spec.box_center, float)
        return VoxelGrid.cube(center, size, spec.voxel_size)
    center = (lo + hi) / 2 if spec.box_center is None else np.asarray(spec.box_center, float)
    return VoxelGrid.cube(center, spec.box_size, spec.voxel_size)


def estimate_memory(grid: VoxelGrid, n_orientations: int) -> int:
    """
    Bytes a query needs.

    Working arrays of one orientation plus a bit-packed mask per orientation.
    """
    n = grid.size
    working = n * (1 + 4 + 4 + 4 + 1) + grid.shape[0] * grid.shape[1] * 4
    return int(working + n_orientations * (n // 8 + 64) + BASE_MEMORY)


def format_bytes(n: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB', 'TiB'):
        if n < 1024 or unit == 'TiB':
            return f'{n:.1f} {unit}'
        n /= 1024
    return f'{n:.1f} TiB'


@dataclass(frozen=True)
class QueryPlan:
    """
    What a query will compute.

    Its box, the labelled region, the orientation classes, and the memory it needs (bytes).
    """

    box: VoxelGrid
    region: VoxelGrid
    start_voxel: tuple[int, int, int]
    reduced: object  # orientations.ReducedGrid
    memory: int

    def memory_message(self, budget: int) -> str:
        shape = 'x'.join(str(v) for v in self.region.shape)
        return (f'this grid needs about {format_bytes(self.memory)} ({shape} voxels x '
                f'{len(self.reduced.quaternions)} orientations), more than the budget of '
                f'{format_bytes(budget)}')


def plan_query(hand: HandGeometry, obj: ObjectShape, position, grid: GridSpec) -> QueryPlan:
    """
    Validate the discretisation of a query and size it, without computing it.

    Raises :class:`QueryError` for a bad grid or a position outside the box.
    """
    grid.validate()
    x = np.asarray(position, dtype=float).reshape(-1)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise QueryError(f'position must be 3 finite numbers (metres), got {x.tolist()}')
    box = make_voxel_grid(hand, obj, grid)
    if box.index_of(x) is None:
        raise QueryError(f'object position {x.tolist()} m is outside the position box '
                         f'(origin {list(box.origin)}, edge {box.edge_length:g} m)')
    region = region_of_interest(hand, obj, box, x)
    reduced = orientations.reduce(orientations.grid(grid.orientations), obj.symmetry)
    return QueryPlan(box, region, region.index_of(x), reduced,
                     estimate_memory(region, len(reduced.quaternions)))


def check_cage(hand: HandGeometry, obj: ObjectShape, position, orientation,
               grid: GridSpec = GridSpec(), mode: str = DEFAULT_MODE,
               progress: Callable[[int, int], None] | None = None,
               memory_budget: int = DEFAULT_MEMORY_BUDGET,
               time_budget: float = DEFAULT_TIME_BUDGET) -> CageResult:
    """
    Decide whether ``hand`` cages ``obj`` at ``position`` (metres) / ``orientation`` (x, y, z, w).

    Parameters
    ----------
    hand
        the hand's geometry at the joint configuration of interest (base frame).
    obj
        the object.
    position, orientation
        the object's start pose in the hand's base frame.
    grid
        the discretisation.
    mode
        ``'nominal'`` (the paper's centre-sample test) or ``'certified'``.
    progress
        called as ``progress(done, total)`` while orientations are evaluated.
    memory_budget
        refuse (``QueryError``) a query whose estimate exceeds this many bytes.
    time_budget
        certified mode refines the orientation grid while the predicted cost
        fits in this many seconds.

    """
    t0 = time.perf_counter()
    if mode not in MODES:
        raise QueryError(f'mode must be one of {MODES}, got {mode!r}')
    x = np.asarray(position, dtype=float).reshape(-1)
    q = normalize_quaternion(orientation)
    rot = quat_to_matrix(q)
    plan = plan_query(hand, obj, x, grid)
    if plan.memory > memory_budget:
        raise QueryError(plan.memory_message(memory_budget))
    box, vgrid, start_voxel, reduced = plan.box, plan.region, plan.start_voxel, plan.reduced
    base = {
        'orientation_samples': int(reduced.samples_represented),
        'voxel_size': vgrid.voxel_size,
        'mode': mode,
        'box_origin': box.origin,
        'box_size': box.edge_length,
        'covering_radius': float(reduced.covering_radius),
    }

    if point_in_collision(hand, obj, x, rot):
        return CageResult(Verdict.IN_COLLISION, True, 0, 0.0, orientations_evaluated=0,
                          compute_time=time.perf_counter() - t0,
                          detail="the object's start pose overlaps the hand", **base)
    if mode == 'certified':
        from .certify import certified_check

        return certified_check(hand, obj, x, q, vgrid, grid.orientations, base, t0, progress,
                               time_budget=time_budget)

    graph, slices = evaluate_all(hand, obj, vgrid, reduced, progress)
    result = classify(graph, slices, vgrid, reduced, start_voxel, q, base)
    note = sound_box_note(hand, obj, box)
    if note:
        result.detail += f'; warning: {note}'
    result.compute_time = time.perf_counter() - t0
    return result


def region_of_interest(hand: HandGeometry, obj: ObjectShape, box: VoxelGrid, position,
                       margin: float | None = None) -> VoxelGrid:
    """
    Return the part of ``box`` where anything can happen.

    Outside the hand's bounding box grown by the object's circumradius the object touches
    nothing, and that outer shell is connected and reaches the box boundary.  Labelling
    only the region inside it (plus ``margin``, default two voxels, and the start
    position) therefore gives the same bounded components, and a component touching the
    region's boundary is exactly one that reaches the box boundary.
    """
    h = box.voxel_size
    margin = 2 * h if margin is None else margin
    lo, hi = hand.bounds()
    grow = obj.circumradius + margin
    x = np.asarray(position, dtype=float)
    lo = np.minimum(lo - grow, x - margin)
    hi = np.maximum(hi + grow, x + margin)
    return box.crop(lo, hi)


__all__ = ['check_cage', 'estimate_memory', 'make_voxel_grid', 'normalize_quaternion',
           'plan_query',
           'QueryPlan', 'format_bytes', 'region_of_interest']
