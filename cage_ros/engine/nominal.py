"""
The nominal evaluation of a query's C-space (no ROS here).

Each representative orientation is rasterised and labelled (:func:`evaluate_all`, lazily
through the cached :class:`SliceStore` of :func:`slice_store`, which certified mode also
uses), the components of neighbouring orientations are linked, and :func:`classify` gives
the paper's verdict (each cell classified by its centre; ``certified=False``).
"""

from __future__ import annotations

import hashlib
import threading
import time

import numpy as np

from .cache import Cache, identity
from .cobstacle import VoxelGrid
from .connectivity import ComponentGraph, OrientationSlice
from .geometry import HandGeometry
from .objects import ObjectShape
from .parallel import evaluate_slices
from .result import CageResult, Verdict
from .rotations import quat_to_matrix


def evaluate_all(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced,
                 progress=None, grow: float = 0.0,
                 store: 'SliceStore | '
                        'None' = None) -> tuple[ComponentGraph, list[OrientationSlice]]:
    """
    Rasterise and label every representative orientation, then link neighbours.

    Free components that touch the boundary of ``vgrid`` count as unbounded, so ``vgrid``
    may be a :func:`region_of_interest` of the user's box.  ``store``: the lazy store of
    these inputs a search has already used (its slices are kept; default: the cached one).
    """
    key = (_fingerprint(hand, obj), vgrid, identity(reduced), float(grow))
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
    """
    The orientation slices of one (hand, object, region, orientation grid), evaluated lazily.

    Only the orientations a search asks for (:meth:`ensure`), in parallel batches.

    ``store[i]`` is slice ``i`` (evaluated on demand); :meth:`complete` evaluates the rest.
    Thread-safe; kept in the evaluation cache, so a later query reuses what is done.
    """

    def __init__(self, hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced,
                 grow: float = 0.0):
        self.hand, self.obj, self.vgrid, self.reduced, self.grow = hand, obj, vgrid, reduced, grow
        self.slices: list[OrientationSlice | None] = [None] * reduced.n
        self.cache_key = None  # set by slice_store: the evaluation cache's key
        self.seconds_per_orientation: float | None = (
            None  # wall time of the last batch, per orientation
        )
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
        """
        Evaluate the orientations ``indices`` that are not evaluated yet.

        (in parallel batches; what a batch computed is kept even if a later one fails).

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
        """Return the component graph of the orientations evaluated so far."""
        slices = list(self.slices)
        done = np.array([s is not None for s in slices])
        edges = np.asarray(self.reduced.edges, dtype=np.int64).reshape(-1, 2)
        return ComponentGraph(slices, edges[done[edges[:, 0]] & done[edges[:, 1]]])


def slice_store(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid, reduced,
                grow: float = 0.0) -> SliceStore:
    """Return the (cached) :class:`SliceStore` of this hand, object, region and grid."""
    key = (_fingerprint(hand, obj), vgrid, identity(reduced), float(grow))
    hit = _EVALUATIONS.get(key)
    if hit is not None and hit[0] is reduced:
        return hit[1]
    store = SliceStore(hand, obj, vgrid, reduced, grow)
    store.cache_key = key
    _EVALUATIONS.put(key, (reduced, store, None), 0)
    return store


#: the last few evaluations (slices and graph), bounded in bytes: a query that changes only
#: the object's start pose (or mode) reuses them
_EVALUATIONS = Cache(max_bytes=256 * 1024**2)


def clear_cache() -> None:
    """Forget cached evaluations (the next query recomputes its C-obstacle)."""
    _EVALUATIONS.clear()


def _fingerprint(hand: HandGeometry, obj: ObjectShape) -> str:
    """Return a digest of the geometry that determines the C-obstacle."""
    h = hashlib.sha1()
    for piece in hand.pieces:
        h.update(np.ascontiguousarray(piece.vertices).tobytes())
    h.update(np.ascontiguousarray(hand.spheres).tobytes())
    h.update(repr((obj.kind, obj.dimensions, obj.radius, obj.source)).encode())
    for part in obj.parts:
        h.update(np.ascontiguousarray(part.vertices).tobytes())
    h.update(np.ascontiguousarray(obj.solid_triangles).tobytes())
    return h.hexdigest()


def start_node(graph: ComponentGraph, slices, vgrid: VoxelGrid, orientation_index: int,
               voxel: tuple[int, int, int]) -> tuple[int | None, str]:
    """
    Return the graph node of the start cell.

    When the start cell's centre is blocked (the object is free but the voxel centre is
    not), the free 26-neighbours decide if they all lie in one component; otherwise the
    start cannot be placed (``None``).
    """
    s = slices[orientation_index]
    flat = np.ravel_multi_index(voxel, vgrid.shape)
    if s.is_free(np.array([flat]))[0]:
        return graph.node(orientation_index, int(s.label_at(np.array([flat]))[0])), ''
    offsets = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                        if (a, b, c) != (0, 0, 0)])
    nb = np.asarray(voxel) + offsets
    nb = nb[np.all((nb >= 0) & (nb < np.asarray(vgrid.shape)), axis=1)]
    flats = np.ravel_multi_index(nb.T, vgrid.shape)
    free = s.is_free(flats)
    if not free.any():
        return None, 'the start cell and all its neighbours are blocked at this resolution'
    nodes = {graph.uf.find(graph.node(orientation_index, int(lab)))
             for lab in s.label_at(flats[free])}
    if len(nodes) > 1:
        return (
            None,
            'the start cell is blocked and its free neighbours lie in different components',
        )
    return nodes.pop(), 'start cell blocked at this resolution; placed by its free neighbours'


def classify(graph: ComponentGraph, slices, vgrid: VoxelGrid, reduced, start_voxel, q,
             base: dict) -> CageResult:
    """Return the nominal verdict from a linked component graph."""
    oi = int(reduced.nearest(q[None])[0])
    node, note = start_node(graph, slices, vgrid, oi, start_voxel)
    count = graph.component_count()
    evaluated = sum(s is not None for s in slices)
    if node is None:
        return CageResult(Verdict.UNCERTAIN, False, count, 0.0, orientations_evaluated=evaluated,
                          detail=f'nominal: {note}', **base)
    if graph.same(node, graph.infinity):
        detail = "nominal: the object's component reaches the box boundary"
        return CageResult(Verdict.ESCAPES, False, count, 0.0, orientations_evaluated=evaluated,
                          detail=(detail + f' ({note})' if note else detail), **base)
    members = graph.members(node)
    voxels = np.unique(np.concatenate([slices[i].bounded_index[slices[i].bounded_label == lab]
                                       for i, lab in members]))
    volume = len(voxels) * vgrid.voxel_size ** 3
    centres = vgrid.centre(np.stack(np.unravel_index(voxels, vgrid.shape), axis=1))
    detail = (f"nominal: the object's component is bounded ({len(members)} components over "
              f'{len({i for i, _ in members})} orientations, {len(voxels)} voxels)')
    return CageResult(Verdict.CAGED, False, count, volume, orientations_evaluated=evaluated,
                      detail=(detail + f'; {note}' if note else detail), caged_voxels=centres,
                      **base)


def sound_box_note(hand: HandGeometry, obj: ObjectShape, vgrid: VoxelGrid) -> str:
    """Empty when the box holds the hand grown by the object's circumradius, else a warning."""
    lo, hi = hand.bounds()
    r = obj.circumradius
    if vgrid.contains_box(lo - r, hi + r):
        return ''
    return ("the position box does not hold the hand grown by the object's circumradius; "
            'boundary cells may not really connect to infinity')


__all__ = ['evaluate_all', 'SliceStore', 'slice_store', 'classify', 'start_node', 'sound_box_note',
           'clear_cache']
