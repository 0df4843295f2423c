"""The caging check that ties the engine together (no ROS here).

``check_cage(hand, obj, position, orientation)`` discretises the object's C-space
(position voxels × an orientation grid reduced by the object's symmetry), rasterises the
C-obstacle per orientation, labels the free voxels, links components of neighbouring
orientations and decides:

* ``IN_COLLISION`` — the object's start pose overlaps the hand (exact test);
* ``ESCAPES`` — the object's component is linked to the box boundary ("infinity");
* ``CAGED`` — it is not;
* ``UNCERTAIN`` — the discretisation cannot place the start pose in one component.

``mode='nominal'`` is the paper's method (each cell classified by its centre); its verdicts
carry ``certified=False``.  ``mode='certified'`` (see :mod:`cage_ros.certify`) proves its
CAGED / ESCAPES answers.
"""

from __future__ import annotations

import enum
import hashlib
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import orientations
from .cobstacle import VoxelGrid, point_in_collision
from .connectivity import ComponentGraph, OrientationSlice
from .parallel import evaluate_slices
from .geometry import HandGeometry, quat_to_matrix
from .objects import ObjectShape

MODES = ("nominal", "certified")
#: the mode used when a caller does not choose one
DEFAULT_MODE = "certified"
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


class QueryError(ValueError):
    """A query that cannot be answered (bad pose, grid, budget …); the message says why."""


@dataclass(frozen=True)
class GridSpec:
    """How the C-space is discretised.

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
            raise QueryError(f"voxel_size must be a finite number > 0 (metres), got {self.voxel_size!r}")
        if self.box_size is not None and not (math.isfinite(self.box_size) and self.box_size > 0):
            raise QueryError(f"box_size must be a finite number > 0 (metres), got {self.box_size!r}")
        if self.orientations not in orientations.VALID_SIZES:
            raise QueryError(f"orientations must be one of {list(orientations.VALID_SIZES)}, "
                             f"got {self.orientations!r}")
        if self.box_center is not None:
            c = np.asarray(self.box_center, dtype=float)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise QueryError(f"box_center must be 3 finite numbers (metres), got {self.box_center!r}")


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
    detail: str = ""
    escape_path: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    box_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    box_size: float = 0.0
    covering_radius: float = 0.0
    caged_voxels: np.ndarray | None = None  # (K, 3) voxel centres of the caged region

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``cage-ros check --json`` schema)."""
        return {
            "verdict": self.verdict.name,
            "certified": bool(self.certified),
            "free_components": int(self.free_components),
            "caged_volume": float(self.caged_volume),
            "orientation_samples": int(self.orientation_samples),
            "orientations_evaluated": int(self.orientations_evaluated),
            "voxel_size": float(self.voxel_size),
            "mode": self.mode,
            "escape_path": [{"position": [float(v) for v in p], "orientation": [float(v) for v in q]}
                            for p, q in self.escape_path],
            "compute_time": float(self.compute_time),
            "detail": self.detail,
            "box_origin": [float(v) for v in self.box_origin],
            "box_size": float(self.box_size),
            "covering_radius": float(self.covering_radius),
        }


def normalize_quaternion(q, what: str = "orientation") -> np.ndarray:
    """``q`` (x, y, z, w) as a unit quaternion; refuses NaN, zero and far-from-unit input."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise QueryError(f"{what} must be 4 finite numbers (x, y, z, w), got {q.tolist()}")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise QueryError(f"{what} quaternion is not unit length (norm {n:.6g}); "
                         "send a normalised (x, y, z, w)")
    return q / n


def make_voxel_grid(hand: HandGeometry, obj: ObjectShape, spec: GridSpec) -> VoxelGrid:
    """The position grid of a query: the spec's box, or the smallest sound box."""
    lo, hi = hand.bounds()
    if spec.box_size is None:
        margin = obj.circumradius + spec.voxel_size
        size = float(np.max(hi - lo) + 2 * margin)
        center = (lo + hi) / 2 if spec.box_center is None else np.asarray(spec.box_center, float)
        return VoxelGrid.cube(center, size, spec.voxel_size)
    center = (lo + hi) / 2 if spec.box_center is None else np.asarray(spec.box_center, float)
    return VoxelGrid.cube(center, spec.box_size, spec.voxel_size)


def estimate_memory(grid: VoxelGrid, n_orientations: int) -> int:
    """Bytes a query needs: working arrays of one orientation plus a bit-packed mask per orientation."""
    n = grid.size
    working = n * (1 + 4 + 4 + 4 + 1) + grid.shape[0] * grid.shape[1] * 4
    return int(working + n_orientations * (n // 8 + 64) + BASE_MEMORY)


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


@dataclass(frozen=True)
class QueryPlan:
    """What a query will compute: its box, the labelled region, the orientation classes,
    and the memory it needs (bytes)."""

    box: VoxelGrid
    region: VoxelGrid
    start_voxel: tuple[int, int, int]
    reduced: object  # orientations.ReducedGrid
    memory: int

    def memory_message(self, budget: int) -> str:
        shape = "x".join(str(v) for v in self.region.shape)
        return (f"this grid needs about {format_bytes(self.memory)} ({shape} voxels x "
                f"{len(self.reduced.quaternions)} orientations), more than the budget of "
                f"{format_bytes(budget)}")


def plan_query(hand: HandGeometry, obj: ObjectShape, position, grid: GridSpec) -> QueryPlan:
    """Validate the discretisation of a query and size it, without computing it.

    Raises :class:`QueryError` for a bad grid or a position outside the box.
    """
    grid.validate()
    x = np.asarray(position, dtype=float).reshape(-1)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise QueryError(f"position must be 3 finite numbers (metres), got {x.tolist()}")
    box = make_voxel_grid(hand, obj, grid)
    if box.index_of(x) is None:
        raise QueryError(f"object position {x.tolist()} m is outside the position box "
                         f"(origin {list(box.origin)}, edge {box.edge_length:g} m)")
    region = region_of_interest(hand, obj, box, x)
    reduced = orientations.reduce(orientations.grid(grid.orientations), obj.symmetry)
    return QueryPlan(box, region, region.index_of(x), reduced,
                     estimate_memory(region, len(reduced.quaternions)))


def check_cage(hand: HandGeometry, obj: ObjectShape, position, orientation,
               grid: GridSpec = GridSpec(), mode: str = DEFAULT_MODE,
               progress: Callable[[int, int], None] | None = None,
               memory_budget: int = DEFAULT_MEMORY_BUDGET,
               time_budget: float = DEFAULT_TIME_BUDGET) -> CageResult:
    """Decide whether ``hand`` cages ``obj`` at ``position`` (metres) / ``orientation`` (x, y, z, w).

    Parameters
    ----------
    hand : the hand's geometry at the joint configuration of interest (base frame).
    obj : the object.
    position, orientation : the object's start pose in the hand's base frame.
    grid : the discretisation.
    mode : ``'nominal'`` (the paper's centre-sample test) or ``'certified'``.
    progress : called as ``progress(done, total)`` while orientations are evaluated.
    memory_budget : refuse (``QueryError``) a query whose estimate exceeds this many bytes.
    time_budget : certified mode refines the orientation grid while the predicted cost
        fits in this many seconds.
    """
    t0 = time.perf_counter()
    if mode not in MODES:
        raise QueryError(f"mode must be one of {MODES}, got {mode!r}")
    x = np.asarray(position, dtype=float).reshape(-1)
    q = normalize_quaternion(orientation)
    rot = quat_to_matrix(q)
    plan = plan_query(hand, obj, x, grid)
    if plan.memory > memory_budget:
        raise QueryError(plan.memory_message(memory_budget))
    box, vgrid, start_voxel, reduced = plan.box, plan.region, plan.start_voxel, plan.reduced
    base = dict(orientation_samples=int(reduced.samples_represented), voxel_size=vgrid.voxel_size,
                mode=mode, box_origin=box.origin, box_size=box.edge_length,
                covering_radius=float(reduced.covering_radius))

    if point_in_collision(hand, obj, x, rot):
        return CageResult(Verdict.IN_COLLISION, True, 0, 0.0, orientations_evaluated=0,
                          compute_time=time.perf_counter() - t0,
                          detail="the object's start pose overlaps the hand", **base)
    if mode == "certified":
        from .certify import certified_check

        return certified_check(hand, obj, x, q, vgrid, grid.orientations, base, t0, progress,
                               time_budget=time_budget)

    graph, slices = evaluate_all(hand, obj, vgrid, reduced, progress)
    result = classify(graph, slices, vgrid, reduced, start_voxel, q, base)
    note = sound_box_note(hand, obj, box)
    if note:
        result.detail += f"; warning: {note}"
    result.compute_time = time.perf_counter() - t0
    return result


def evaluate_all(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced,
                 progress=None, grow: float = 0.0,
                 store: "SliceStore | None" = None) -> tuple[ComponentGraph, list[OrientationSlice]]:
    """Rasterise and label every representative orientation, then link neighbours.

    Free components that touch the boundary of ``vgrid`` count as unbounded, so ``vgrid``
    may be a :func:`region_of_interest` of the user's box.  ``store``: the lazy store of
    these inputs a search has already used (its slices are kept; default: the cached one).
    """
    key = (_fingerprint(hand, obj), vgrid, id(reduced), float(grow))
    if store is None:
        store = slice_store(hand, obj, vgrid, reduced, grow)
    hit = _EVALUATIONS.get(key)
    if hit is not None and hit[1] is store and hit[2] is not None:
        if progress is not None:
            progress(len(store), len(store))
        return hit[2], list(store.slices)
    slices = store.complete(progress)
    graph = ComponentGraph(slices, reduced.edges)
    _EVALUATIONS.put(key, (reduced, store, graph), store.nbytes)
    return graph, slices


class SliceStore:
    """The orientation slices of one (hand, object, region, orientation grid), evaluated
    lazily: only the orientations a search asks for (:meth:`ensure`), in parallel batches.

    ``store[i]`` is slice ``i`` (evaluated on demand); :meth:`complete` evaluates the rest.
    Thread-safe; kept in the evaluation cache, so a later query reuses what is done.
    """

    def __init__(self, hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced,
                 grow: float = 0.0):
        self.hand, self.obj, self.vgrid, self.reduced, self.grow = hand, obj, vgrid, reduced, grow
        self.slices: list[OrientationSlice | None] = [None] * reduced.n
        self.cache_key = None  # set by slice_store: the evaluation cache's key
        self.seconds_per_orientation: float | None = None  # wall time of the last batch, per orientation
        self.eval_seconds = 0.0  # wall time spent evaluating, in all
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.slices)

    def __getitem__(self, i: int) -> OrientationSlice:
        s = self.slices[i]
        if s is None:
            self.ensure([i])
            s = self.slices[i]
        return s

    @property
    def evaluated(self) -> int:
        return sum(s is not None for s in self.slices)

    @property
    def nbytes(self) -> int:
        return sum(s.nbytes for s in self.slices if s is not None)

    #: orientations evaluated per batch of :meth:`ensure` (``check`` runs between batches)
    BATCH = 32

    def ensure(self, indices, progress=None, check=None, batch_size=None) -> None:
        """Evaluate the orientations ``indices`` that are not evaluated yet (in parallel
        batches; what a batch computed is kept even if a later one fails).

        ``progress(done, total)`` counts evaluated orientations of the whole grid;
        ``check()`` runs before each batch and may raise to stop (a deadline);
        ``batch_size()`` (default :attr:`BATCH`) is asked before each batch.  The lock is
        held only to pick a batch and to store its slices: two threads on one store never
        wait for each other's evaluation (at worst both compute an orientation once).
        """
        todo = sorted({int(i) for i in indices})
        grew = False
        try:
            k = 0
            while k < len(todo):
                with self._lock:
                    while k < len(todo) and self.slices[todo[k]] is not None:
                        k += 1
                    if k >= len(todo):
                        break
                    if check is not None:
                        check()
                    size = self.BATCH if batch_size is None else max(1, int(batch_size()))
                    batch = [i for i in todo[k:k + size] if self.slices[i] is None]
                    k += size
                    done0 = self.evaluated
                total = len(self.slices)
                step = None if progress is None else (lambda d, _n: progress(done0 + d, total))
                rotations = quat_to_matrix(self.reduced.quaternions[batch])
                t = time.perf_counter()
                out = evaluate_slices(self.hand, self.obj, self.vgrid, rotations, grow=self.grow,
                                      progress=step)
                seconds = time.perf_counter() - t
                with self._lock:
                    for i, s in zip(batch, out):
                        if self.slices[i] is None:
                            self.slices[i] = s
                    self.seconds_per_orientation = seconds / len(batch)
                    self.eval_seconds += seconds
                grew = True
        finally:
            if grew and self.cache_key is not None:
                _EVALUATIONS.resize(self.cache_key, self.nbytes)

    def complete(self, progress=None) -> list[OrientationSlice]:
        """Every slice (evaluating the missing ones)."""
        self.ensure(range(len(self.slices)), progress)
        if progress is not None:
            progress(len(self.slices), len(self.slices))
        return list(self.slices)

    def partial_graph(self) -> ComponentGraph:
        """The component graph of the orientations evaluated so far."""
        slices = list(self.slices)
        done = np.array([s is not None for s in slices])
        edges = np.asarray(self.reduced.edges, dtype=np.int64).reshape(-1, 2)
        return ComponentGraph(slices, edges[done[edges[:, 0]] & done[edges[:, 1]]])


def slice_store(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced,
                grow: float = 0.0) -> SliceStore:
    """The (cached) :class:`SliceStore` of this hand, object, region and grid."""
    key = (_fingerprint(hand, obj), vgrid, id(reduced), float(grow))
    hit = _EVALUATIONS.get(key)
    if hit is not None and hit[0] is reduced:
        return hit[1]
    store = SliceStore(hand, obj, vgrid, reduced, grow)
    store.cache_key = key
    _EVALUATIONS.put(key, (reduced, store, None), 0)
    return store


class _EvaluationCache:
    """The last few evaluations (slices and graph), bounded in bytes; thread-safe.

    A query that changes only the object's start pose (or mode) reuses them.
    """

    def __init__(self, max_bytes: int = 256 * 1024**2):
        self.max_bytes = max_bytes
        self._items: dict = {}
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            item = self._items.pop(key, None)
            if item is not None:
                self._items[key] = item  # most recent last
            return None if item is None else item[0]

    def put(self, key, value, nbytes: int) -> None:
        with self._lock:
            self._items.pop(key, None)
            if nbytes > self.max_bytes:
                return
            self._items[key] = (value, nbytes)
            while sum(n for _, n in self._items.values()) > self.max_bytes:
                self._items.pop(next(iter(self._items)))

    def resize(self, key, nbytes: int) -> None:
        """Record that the value under ``key`` now holds ``nbytes`` (it grew in place)."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return
            self._items[key] = (item[0], nbytes)
            if nbytes > self.max_bytes:
                self._items.pop(key)
            while sum(n for _, n in self._items.values()) > self.max_bytes:
                self._items.pop(next(iter(self._items)))

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


_EVALUATIONS = _EvaluationCache()


def clear_cache() -> None:
    """Forget cached evaluations (the next query recomputes its C-obstacle)."""
    _EVALUATIONS.clear()


def _fingerprint(hand: HandGeometry, obj: ObjectShape) -> str:
    """A digest of the geometry that determines the C-obstacle."""
    h = hashlib.sha1()
    for piece in hand.pieces:
        h.update(np.ascontiguousarray(piece.vertices).tobytes())
    h.update(np.ascontiguousarray(hand.spheres).tobytes())
    h.update(repr((obj.kind, obj.dimensions, obj.radius, obj.source)).encode())
    for part in obj.parts:
        h.update(np.ascontiguousarray(part.vertices).tobytes())
    h.update(np.ascontiguousarray(obj.solid_triangles).tobytes())
    return h.hexdigest()


def region_of_interest(hand: HandGeometry, obj: ObjectShape, box: VoxelGrid, position,
                       margin: float | None = None) -> VoxelGrid:
    """The part of ``box`` where anything can happen.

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


def start_node(graph: ComponentGraph, slices, vgrid: VoxelGrid, orientation_index: int,
               voxel: tuple[int, int, int]) -> tuple[int | None, str]:
    """The graph node of the start cell.

    When the start cell's centre is blocked (the object is free but the voxel centre is
    not), the free 26-neighbours decide if they all lie in one component; otherwise the
    start cannot be placed (``None``).
    """
    s = slices[orientation_index]
    flat = np.ravel_multi_index(voxel, vgrid.shape)
    if s.is_free(np.array([flat]))[0]:
        return graph.node(orientation_index, int(s.label_at(np.array([flat]))[0])), ""
    offsets = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                        if (a, b, c) != (0, 0, 0)])
    nb = np.asarray(voxel) + offsets
    nb = nb[np.all((nb >= 0) & (nb < np.asarray(vgrid.shape)), axis=1)]
    flats = np.ravel_multi_index(nb.T, vgrid.shape)
    free = s.is_free(flats)
    if not free.any():
        return None, "the start cell and all its neighbours are blocked at this resolution"
    nodes = {graph.uf.find(graph.node(orientation_index, int(lab)))
             for lab in s.label_at(flats[free])}
    if len(nodes) > 1:
        return None, "the start cell is blocked and its free neighbours lie in different components"
    return nodes.pop(), "start cell blocked at this resolution; placed by its free neighbours"


def classify(graph: ComponentGraph, slices, vgrid: VoxelGrid, reduced, start_voxel, q,
             base: dict) -> CageResult:
    """The nominal verdict from a linked component graph."""
    oi = int(reduced.nearest(q[None])[0])
    node, note = start_node(graph, slices, vgrid, oi, start_voxel)
    count = graph.component_count()
    evaluated = sum(s is not None for s in slices)
    if node is None:
        return CageResult(Verdict.UNCERTAIN, False, count, 0.0, orientations_evaluated=evaluated,
                          detail=f"nominal: {note}", **base)
    if graph.same(node, graph.infinity):
        detail = "nominal: the object's component reaches the box boundary"
        return CageResult(Verdict.ESCAPES, False, count, 0.0, orientations_evaluated=evaluated,
                          detail=(detail + f" ({note})" if note else detail), **base)
    members = graph.members(node)
    voxels = np.unique(np.concatenate([slices[i].bounded_index[slices[i].bounded_label == lab]
                                       for i, lab in members]))
    volume = len(voxels) * vgrid.voxel_size ** 3
    centres = vgrid.centre(np.stack(np.unravel_index(voxels, vgrid.shape), axis=1))
    detail = (f"nominal: the object's component is bounded ({len(members)} components over "
              f"{len({i for i, _ in members})} orientations, {len(voxels)} voxels)")
    return CageResult(Verdict.CAGED, False, count, volume, orientations_evaluated=evaluated,
                      detail=(detail + f"; {note}" if note else detail), caged_voxels=centres, **base)


def sound_box_note(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid) -> str:
    """Empty when the box holds the hand grown by the object's circumradius, else a warning."""
    lo, hi = hand.bounds()
    r = obj.circumradius
    if vgrid.contains_box(lo - r, hi + r):
        return ""
    return ("the position box does not hold the hand grown by the object's circumradius; "
            "boundary cells may not really connect to infinity")


__all__ = ["Verdict", "GridSpec", "CageResult", "QueryError", "check_cage", "MODES",
           "estimate_memory", "make_voxel_grid", "normalize_quaternion", "plan_query", "clear_cache"]
