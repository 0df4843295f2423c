"""
Clearance lower bounds for many object poses at once (no ROS here).

:class:`PairKernel` evaluates, for a batch of poses ``(x_k, R_k)``, the same clearance
lower bound as :func:`cage_ros.engine.escape.clearance` computes one pose at a time for convex
hand pieces and convex object parts:

    c(x, R) = min over pairs (piece, part) of  max over candidate axes n of
              [ min_{w ∈ part} n·(R w + x) − max_{v ∈ piece} n·v ]

The candidate axes of a pair are those of :func:`cage_ros.engine.geometry.minkowski_halfspaces`
(the piece's facet normals, the rotated part's facet normals, the normalised cross
products of their edge directions; a cross product shorter than 1e-9 is dropped), each
with both signs, plus the six coordinate directions — exactly the rows of a
:class:`cage_ros.engine.geometry.PairTable`.  Each bracket is the gap between the two convex sets
along ``n`` (a unit vector), so each is a lower bound on their distance, and the pair is
in contact or overlaps iff every bracket is ``<= 0`` (the separating-axis theorem over the
same candidate set that :func:`cage_ros.engine.cobstacle.point_in_collision` uses).  Only the
order of floating-point operations differs from the one-pose code.

Pieces (and parts) are grouped by their numbers of vertices, facets and edges so that
each group is one dense array computation; the Python cost is per group, not per pair.
Hand *spheres* are not handled here (:meth:`PairKernel.clearances` adds the one-pose
sphere bound for them) and the hand's ``under_approximation`` is subtracted.

:func:`motion_is_free` is :func:`cage_ros.engine.escape._bisect`'s proof, breadth first: the
clearances of a whole level of midpoints are evaluated in one batch.
"""

from __future__ import annotations

import math

import numpy as np

from .cache import Cache, identity
from .geometry import HandGeometry, pair_halfspace_table, PairTable, point_piece_distance
from .objects import ObjectShape
from .rotations import quat_to_matrix

try:  # built by `pip install -e .` / colcon from _kernels.c; the numpy code is the fallback
    from . import _kernels as _compiled
except ImportError:  # pragma: no cover - a build without a C compiler
    _compiled = None

#: a pose whose clearance is below this (metres) counts as touching (as in escape.py)
CONTACT_TOL = 1e-8
#: deepest halving of a motion's parameter interval
MAX_DEPTH = 40
#: most clearance evaluations spent on proving one motion free
MAX_STEP_EVALS = 4000
#: cross products shorter than this are dropped (as in geometry.minkowski_halfspaces)
_CROSS_EPS = 1e-9
#: most poses × pairs × candidates evaluated in one array operation
_CHUNK = 400_000

_AXES = np.concatenate([np.eye(3), -np.eye(3)])


def _sign_unique(dirs: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Rows of ``dirs`` with ``-d`` duplicates dropped (gaps are taken along both signs)."""
    dirs = np.asarray(dirs, dtype=float).reshape(-1, 3)
    if len(dirs) == 2 and abs(abs(float(dirs[0] @ dirs[1])) - 1.0) <= tol:
        return dirs[:1]  # a flat piece's ±n (mesh triangles): the common case, quickly
    out: list[np.ndarray] = []
    for d in dirs:
        if not any(abs(abs(float(d @ m)) - 1.0) <= tol for m in out):
            out.append(d)
    return np.array(out).reshape(-1, 3)


def _group(pieces) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """
    Pieces grouped by their vertex, facet (up to sign) and edge counts.

    ``(V (G, nv, 3), F (G, nf, 3), E (G, ne, 3))`` stacked arrays.
    """
    groups: dict[tuple, list] = {}
    for p in pieces:
        f = _sign_unique(p.face_normals)
        e = np.asarray(p.edge_dirs, dtype=float).reshape(-1, 3)
        groups.setdefault((len(p.vertices), len(f), len(e)), []).append((p.vertices, f, e))
    return [tuple(np.stack([m[i] for m in members]).astype(float) for i in range(3))
            for members in groups.values()]


def _flatten(polys) -> tuple:
    """
    Return convex polytopes in the compiled kernel's layout.

    Vertices, facet normals (up to sign) and edge directions of convex polytopes as
    stacked rows with start indices (the compiled kernel's layout).
    """
    rows: list[list[np.ndarray]] = [[], [], []]
    starts = [[0], [0], [0]]
    for p in polys:
        for i, arr in enumerate((p.vertices, _sign_unique(p.face_normals), p.edge_dirs)):
            arr = np.asarray(arr, dtype=float).reshape(-1, 3)
            rows[i].append(arr)
            starts[i].append(starts[i][-1] + len(arr))
    out = []
    for i in range(3):
        out.append(np.ascontiguousarray(np.concatenate(rows[i]) if rows[i] else np.zeros((0, 3))))
        out.append(np.asarray(starts[i], dtype=np.int64))
    return tuple(out)


class PairKernel:
    """
    Batched clearance lower bounds between ``hand`` and ``obj`` (polytope objects).

    Build it once per (hand geometry, object); :func:`kernel` caches them.
    """

    def __init__(self, hand: HandGeometry, obj: ObjectShape):
        if obj.is_sphere:
            raise ValueError('PairKernel handles polytope objects; spheres need no rotation')
        self.hand, self.obj = hand, obj
        self.piece_groups = _group(hand.pieces)
        self.part_groups = _group(obj.parts)
        self._flat = _flatten(hand.pieces) + _flatten(obj.parts)

    # ------------------------------------------------------------------ the bound

    def clearances(self, positions, rotations) -> np.ndarray:
        """
        Return clearance lower bounds (metres) of many poses.

        Clearance lower bounds (metres) of the poses ``positions`` (K, 3) /
        ``rotations`` (K, 3, 3) or unit quaternions (K, 4); the hand's
        ``under_approximation`` is subtracted.
        """
        x = np.ascontiguousarray(positions, dtype=float).reshape(-1, 3)
        r = np.ascontiguousarray(rotations, dtype=float)
        quats = r.ndim == 2 and r.shape[-1] == 4
        if _compiled is not None and len(self.hand.pieces) and len(self.obj.parts):
            best = np.empty(len(x))
            _compiled.clearances(*self._flat, x, r.reshape(len(x), 4 if quats else 9), best)
        else:
            r = quat_to_matrix(r) if quats else r.reshape(-1, 3, 3)
            best = self.clearances_numpy(x, r)
        if len(self.hand.spheres):
            # one pose at a time (hands with spheres are rare; this is the exact code)
            sph = np.array([_sphere_clearance(self.hand, self.obj, xi, ri) for xi,
                            ri in zip(x, r)])
            best = np.minimum(best, sph + self.hand.under_approximation)
        return best - self.hand.under_approximation

    def clearances_numpy(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """
        Return the polytope part of :meth:`clearances` in numpy.

        (the reference; no spheres, no ``under_approximation``).
        """
        best = np.full(len(x), np.inf)
        for pg in self.piece_groups:
            for wg in self.part_groups:
                best = np.minimum(best, self._block(pg, wg, x, r))
        return best

    def segment_hits(self, xa, xb, rotation, grow: float) -> bool:
        """
        Tell whether a translation meets some pair's grown C-obstacle.

        Does the translation of reference points ``[xa, xb]`` at ``rotation`` (a matrix or a
        unit quaternion) meet some pair's C-obstacle with every half-space grown by ``grow``
        (metres)?  The Cyrus–Beck clip of :meth:`cage_ros.engine.geometry.PairTable.segment_hits`,
        over the same rows.
        """
        xa = np.ascontiguousarray(xa, dtype=float)
        xb = np.ascontiguousarray(xb, dtype=float)
        r = np.ascontiguousarray(rotation, dtype=float)
        if not (len(self.hand.pieces) and len(self.obj.parts)):
            return False
        if _compiled is not None:
            return bool(_compiled.segment_hits(*self._flat, xa, xb, r.reshape(-1), float(grow)))
        if r.shape == (4,):
            r = quat_to_matrix(r)
        return pair_table(self.hand, self.obj, r).segment_hits(xa, xb, grow)

    def _block(self, pg, wg, x, r) -> np.ndarray:
        """Return per pose the min over the block's pairs of max over candidate axes of the gap."""
        v, f, e = pg              # (G, nv, 3), (G, nf, 3), (G, ne, 3)
        w, fw, ew = wg            # (P, nw, 3), (P, nfw, 3), (P, new, 3)
        g, p = len(v), len(w)
        n_cand = f.shape[1] + fw.shape[1] + e.shape[1] * ew.shape[1]
        per_pose = g * p * (2 * n_cand + 6) * (v.shape[1] + w.shape[1])
        step = max(1, _CHUNK // max(per_pose, 1))
        out = np.empty(len(x))
        for s in range(0, len(x), step):
            out[s:s + step] = self._block_chunk(v, f, e, w, fw, ew, x[s:s + step], r[s:s + step])
        return out

    @staticmethod
    def _block_chunk(v, f, e, w, fw, ew, x, r) -> np.ndarray:
        """Per pose, min over the block's (piece, part) pairs of the largest gap."""
        k, g, p = len(x), len(v), len(w)
        best = np.full((k, g, p), -np.inf)
        # the object's vertices rotated (world orientation, reference point at the origin)
        wr = np.matmul(w[None], np.swapaxes(r, 1, 2)[:, None])             # (K, P, nw, 3)
        # (A) the pieces' facet normals (world, fixed): object range n·x + n·(R w)
        if f.shape[1]:
            nf = f.shape[1]
            fn = f.reshape(-1, 3)                                           # (G·nf, 3)
            proj = np.matmul(wr, fn.T)                                      # (K, P, nw, G·nf)
            omin = proj.min(axis=2) + (x @ fn.T)[:, None]                   # (K, P, G·nf)
            omax = proj.max(axis=2) + (x @ fn.T)[:, None]
            pv = np.einsum('gvd,gfd->gfv', v, f)                            # (G, nf, nv)
            pmin, pmax = pv.min(axis=2).reshape(-1), pv.max(axis=2).reshape(-1)
            gap = np.maximum(omin - pmax, pmin - omax)                      # (K, P, G·nf)
            best = np.maximum(best, gap.reshape(k, p, g, nf).max(axis=3).transpose(0, 2, 1))
        # the pieces' vertices in the object's frame: Rᵀ(v − x)
        vo = np.matmul(v[None] - x[:, None, None, :], r[:, None])           # (K, G, nv, 3)
        # (B) the parts' facet normals (object frame, fixed)
        if fw.shape[1]:
            nfw = fw.shape[1]
            ow = np.einsum('pwd,pfd->pfw', w, fw)                           # (P, nfw, nw)
            omin, omax = ow.min(axis=2).reshape(-1), ow.max(axis=2).reshape(-1)
            proj = np.matmul(vo, fw.reshape(-1, 3).T)                       # (K, G, nv, P·nfw)
            gap = np.maximum(omin - proj.max(axis=2), proj.min(axis=2) - omax)
            best = np.maximum(best, gap.reshape(k, g, p, nfw).max(axis=3))
        # (C) cross products of edge directions, in the object's frame: (Rᵀe) × e_w
        if e.shape[1] and ew.shape[1]:
            eo = np.matmul(e[None], r[:, None])                             # (K, G, ne, 3)
            cross = np.cross(eo[:, :, None, :, None, :], ew[None, None, :, None, :, :])
            cross = cross.reshape(k, g, p, -1, 3)                           # (K, G, P, C, 3)
            norms = np.linalg.norm(cross, axis=-1)
            keep = norms > _CROSS_EPS
            n = cross / np.where(keep, norms, 1.0)[..., None]
            pp = np.matmul(n, np.swapaxes(vo, 2, 3)[:, :, None])            # (K, G, P, C, nv)
            op = np.matmul(n, np.swapaxes(w, 1, 2)[None, None])             # (K, G, P, C, nw)
            gap = np.maximum(op.min(axis=4) - pp.max(axis=4), pp.min(axis=4) - op.max(axis=4))
            best = np.maximum(best, np.where(keep, gap, -np.inf).max(axis=3))
        # (D) the six coordinate directions (the pair's bounding boxes)
        vlo, vhi = v.min(axis=1), v.max(axis=1)                             # (G, 3)
        wlo, whi = wr.min(axis=2) + x[:, None], wr.max(axis=2) + x[:, None]  # (K, P, 3)
        axis_gap = np.maximum(wlo[:, None] - vhi[None, :, None], vlo[None, :, None] - whi[:, None])
        best = np.maximum(best, axis_gap.max(axis=3))
        return best.min(axis=(1, 2))


#: most cached pair tables (one per rotation; a leg, a shortcut and a check share theirs)
_PAIR_TABLE_CACHE_SIZE = 256
#: most bytes the cached pair tables may hold together
_PAIR_TABLE_CACHE_BYTES = 32 * 1024**2
_PAIR_TABLES = Cache(max_items=_PAIR_TABLE_CACHE_SIZE, max_bytes=_PAIR_TABLE_CACHE_BYTES)


def pair_table(hand: HandGeometry, obj: ObjectShape, rotation) -> PairTable:
    """
    Return the :class:`~cage_ros.engine.geometry.PairTable` of a hand and an object at a rotation.

    Return the :class:`~cage_ros.engine.geometry.PairTable` of ``hand`` and ``obj`` at ``rotation``
    (cached by rotation: a leg, its shortcuts and its checks share one).
    """
    r = np.ascontiguousarray(rotation, dtype=float)
    key = (identity(hand, obj), r.tobytes())
    hit = _PAIR_TABLES.get(key)
    if hit is not None:
        return hit
    table = pair_halfspace_table(hand.pieces, obj.parts, r)
    nbytes = table.normals.nbytes + table.offsets.nbytes
    if nbytes > _PAIR_TABLE_CACHE_BYTES // 8:
        return table  # a huge hand (mesh triangles): not worth keeping
    _PAIR_TABLES.put(key, table, nbytes)
    return table


def _sphere_clearance(hand: HandGeometry, obj: ObjectShape, x, r) -> float:
    """Clearance lower bound between a polytope object and the hand's *spheres* only."""
    best = math.inf
    for sphere in hand.spheres:
        local = (sphere[:3] - x) @ r
        for part in obj.parts:
            best = min(best, float(point_piece_distance(local[None], part)[0]) - sphere[3])
    return best - hand.under_approximation


_KERNELS = Cache(max_items=16)


def kernel(hand: HandGeometry, obj: ObjectShape) -> PairKernel:
    """Return the :class:`PairKernel` of ``hand`` and ``obj`` (a few are kept)."""
    hit = _KERNELS.get(identity(hand, obj))
    if hit is not None:
        return hit
    k = PairKernel(hand, obj)
    _KERNELS.put(identity(hand, obj), k)
    return k


# ---------------------------------------------------------------------- motions

def motion_is_free(clear_at, reach: float, max_evals: int = MAX_STEP_EVALS,
                   first: int = 9) -> bool:
    """
    Return True when a motion with parameter ``t ∈ [0, 1]`` is proved collision-free.

    ``clear_at(ts)`` returns clearance lower bounds at the parameters ``ts`` (an array);
    ``reach`` bounds how far any object point moves per unit of ``t``.  An interval
    ``[a, b]`` is free when both ends are clear (``> CONTACT_TOL``) and
    ``c_a + c_b > reach·(b − a) + 2·CONTACT_TOL`` (see escape.py's module docstring);
    otherwise it is halved, a whole level of midpoints in one call.  The motion starts on
    ``first`` equally spaced parameters.  Gives up (False) past ``MAX_DEPTH`` halvings or
    ``max_evals`` evaluations.
    """
    ts = np.linspace(0.0, 1.0, max(2, int(first)))
    cs = np.asarray(clear_at(ts), dtype=float)
    evals = len(ts)
    if np.any(cs <= CONTACT_TOL):
        return False
    a, b = ts[:-1], ts[1:]
    ca, cb = cs[:-1], cs[1:]
    depth = math.ceil(math.log2(max(len(ts) - 1, 1)))
    while len(a):
        open_ = ca + cb <= reach * (b - a) + 2 * CONTACT_TOL
        a, b, ca, cb = a[open_], b[open_], ca[open_], cb[open_]
        if not len(a):
            return True
        depth += 1
        if depth > MAX_DEPTH or evals + len(a) > max_evals:
            return False
        m = (a + b) / 2.0
        cm = np.asarray(clear_at(m), dtype=float)
        evals += len(m)
        if np.any(cm <= CONTACT_TOL):
            return False
        a, b, ca, cb = np.concatenate([a, m]), np.concatenate([m, b]), \
            np.concatenate([ca, cm]), np.concatenate([cm, cb])
    return True
