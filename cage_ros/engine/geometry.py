"""
Convex pieces and the Minkowski-sum half-space test that the C-obstacle is built from.

Conventions
-----------
* All coordinates are metres, in the hand's base frame unless stated otherwise.
* An object at position ``x`` (its reference point) with rotation matrix ``R`` occupies
  ``x + R @ O`` where ``O`` is the object's body in its own frame.
* A robot piece ``P`` (a convex set) and the object overlap iff ``x`` lies in the
  C-obstacle ``P ⊕ (−R·O)`` (Minkowski sum).  For convex polytopes this set is again a
  convex polytope whose facet normals are among: the facet normals of ``P``, the facet
  normals of ``R·O`` and the cross products of an edge direction of ``P`` with an edge
  direction of ``R·O``.  Testing ``n·x <= h(n)`` for every candidate normal ``n``, with the
  support function ``h(n) = h_P(n) + h_O(−Rᵀn)``, is therefore an *exact* membership test
  (extra normals only add valid supporting half-spaces).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
import itertools
import math
import threading

import numpy as np

try:  # built by `pip install -e .` / colcon from _kernels.c; the numpy code is the fallback
    from . import _kernels as _compiled
except ImportError:  # pragma: no cover - a build without a C compiler
    _compiled = None

_EPS = 1e-12


def _unique_directions(dirs: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Return unit directions with duplicates removed, ``d`` and ``-d`` counted as one."""
    dirs = np.asarray(dirs, dtype=float).reshape(-1, 3)
    if len(dirs) == 0:
        return np.zeros((0, 3))
    norms = np.linalg.norm(dirs, axis=1)
    dirs = dirs[norms > tol] / norms[norms > tol, None]
    # canonical sign: first non-negligible component positive
    out: list[np.ndarray] = []
    for d in dirs:
        k = int(np.argmax(np.abs(d) > 1e-9))
        if d[k] < 0:
            d = -d
        if not any(abs(float(np.dot(d, e))) > 1.0 - tol for e in out):
            out.append(d)
    return np.array(out).reshape(-1, 3)


@dataclass(frozen=True)
class ConvexPiece:
    """
    A convex polytope (possibly degenerate: a point, a segment, a flat polygon).

    Attributes
    ----------
    vertices : (V, 3) float array, metres.
    face_normals : (F, 3) unit outward normals of the facets.  A flat polygon has its two
        normals ``±n``; a segment or a point has none.
    edge_dirs : (E, 3) unit edge directions, each listed once (sign is irrelevant).

    """

    vertices: np.ndarray
    face_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    edge_dirs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @staticmethod
    def from_points(points: np.ndarray, tol: float = 1e-10) -> 'ConvexPiece':
        """
        Return the convex hull of ``points`` (N, 3), with its facet normals and edge directions.

        Handles the degenerate cases: one point, collinear points (a segment) and coplanar
        points (a flat convex polygon).
        """
        from scipy.spatial import ConvexHull

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(pts) == 0:
            raise ValueError('a convex piece needs at least one point')
        centred = pts - pts.mean(axis=0)
        scale = max(float(np.abs(centred).max()), _EPS)
        _, s, vt = np.linalg.svd(centred / scale, full_matrices=False)
        s = np.concatenate([s, np.zeros(3 - len(s))])
        rank = int(np.sum(s > 1e-9))
        if rank == 0:
            return ConvexPiece(pts[:1].copy())
        if rank == 1:
            t = centred @ vt[0]
            ends = pts[[int(np.argmin(t)), int(np.argmax(t))]]
            return ConvexPiece(ends, np.zeros((0, 3)), _unique_directions(ends[1] - ends[0]))
        if rank == 2:
            normal = vt[2]
            uv = centred @ vt[:2].T
            hull = ConvexHull(uv)
            verts = pts[hull.vertices]
            ring = np.roll(verts, -1, axis=0) - verts
            return ConvexPiece(verts, np.array([normal, -normal]), _unique_directions(ring))
        hull = ConvexHull(pts)
        verts = pts[hull.vertices]
        normals = hull.equations[:, :3]
        normals = _unique_facet_normals(normals)
        # true polytope edges only: qhull triangulates facets, and the diagonals it adds
        # would be harmless extra candidate normals but cost time.
        edges = _true_edges(pts, hull, tol)
        return ConvexPiece(verts, normals, _unique_directions(edges))

    @staticmethod
    def segment(a, b) -> 'ConvexPiece':
        return ConvexPiece.from_points(np.array([a, b], dtype=float))

    @property
    def is_segment(self) -> bool:
        return len(self.vertices) == 2 and len(self.face_normals) == 0

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> 'ConvexPiece':
        """Return this piece moved by ``p -> rotation @ p + translation``."""
        r = np.asarray(rotation, dtype=float)
        t = np.asarray(translation, dtype=float)
        return ConvexPiece(self.vertices @ r.T + t, self.face_normals @ r.T, self.edge_dirs @ r.T)

    def support(self, directions: np.ndarray) -> np.ndarray:
        """Support function ``h(n) = max_v n·v`` for each row of ``directions`` (N, 3)."""
        return np.max(np.asarray(directions) @ self.vertices.T, axis=1)


#: up to this many points, :func:`facet_normals` and :func:`hull_ring_2d` work without
#: qhull (scipy.spatial costs 0.3-1 s to import in a fresh process)
SMALL_HULL_POINTS = 48


def facet_normals(points: np.ndarray) -> np.ndarray:
    """
    Return the unit outward facet normals of the convex hull of ``points``.

    Return unit outward normals (F, 3) of the facets of the convex hull of ``points`` (N, 3),
    each facet once; the points must span 3-D.

    Small sets (:data:`SMALL_HULL_POINTS`) are done by brute force — every plane through
    three points with all points on one side is a facet plane — larger ones by qhull.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) > SMALL_HULL_POINTS:
        from scipy.spatial import ConvexHull

        return _unique_facet_normals(ConvexHull(pts).equations[:, :3])
    centred = pts - pts.mean(axis=0)
    scale = max(float(np.abs(centred).max()), _EPS)
    c = centred / scale
    i, j, k = np.array(list(itertools.combinations(range(len(c)), 3))).T
    n = np.cross(c[j] - c[i], c[k] - c[i])
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-9
    n = n[good] / norm[good, None]
    d = c @ n.T - np.einsum('ij,ij->i', c[i[good]], n)  # (N, planes): signed distances
    tol = 1e-9
    out = np.concatenate([n[np.all(d <= tol, axis=0)], -n[np.all(d >= -tol, axis=0)]])
    return _unique_facet_normals(out)


def hull_ring_2d(uv: np.ndarray) -> np.ndarray:
    """
    Return the indices of the convex hull's vertices of the 2-D points ``uv`` (N, 2).

    Counter-clockwise (Andrew's monotone chain; collinear points on an edge are dropped).
    """
    uv = np.asarray(uv, dtype=float)
    order = sorted(range(len(uv)), key=lambda a: (uv[a, 0], uv[a, 1]))
    if len(order) < 3:
        return np.array(order, dtype=np.int64)
    scale = max(float(np.abs(uv - uv.mean(axis=0)).max()), _EPS)

    def turn(o, a, b):
        return ((uv[a, 0] - uv[o, 0]) * (uv[b, 1] - uv[o, 1])
                - (uv[a, 1] - uv[o, 1]) * (uv[b, 0] - uv[o, 0])) / (scale * scale)

    lower: list[int] = []
    for a in order:
        while len(lower) >= 2 and turn(lower[-2], lower[-1], a) <= 1e-12:
            lower.pop()
        lower.append(a)
    upper: list[int] = []
    for a in reversed(order):
        while len(upper) >= 2 and turn(upper[-2], upper[-1], a) <= 1e-12:
            upper.pop()
        upper.append(a)
    return np.array(lower[:-1] + upper[:-1], dtype=np.int64)


def _unique_facet_normals(normals: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    out: list[np.ndarray] = []
    for n in normals:
        n = n / np.linalg.norm(n)
        if not any(float(np.dot(n, m)) > 1.0 - tol for m in out):
            out.append(n)
    return np.array(out).reshape(-1, 3)


def _true_edges(pts: np.ndarray, hull, tol: float) -> np.ndarray:
    """Edge vectors shared by two hull triangles whose planes differ."""
    from collections import defaultdict

    owners: dict[tuple[int, int], list[int]] = defaultdict(list)
    for f, simplex in enumerate(hull.simplices):
        for i in range(3):
            a, b = int(simplex[i]), int(simplex[(i + 1) % 3])
            owners[(min(a, b), max(a, b))].append(f)
    edges = []
    for (a, b), fs in owners.items():
        if len(fs) == 2:
            n1 = hull.equations[fs[0], :3]
            n2 = hull.equations[fs[1], :3]
            if float(np.dot(n1, n2)) < 1.0 - 1e-9:
                edges.append(pts[b] - pts[a])
    return np.array(edges).reshape(-1, 3)


@dataclass(frozen=True)
class HandGeometry:
    """
    The hand's collision geometry at one joint configuration, in the hand's base frame.

    Attributes
    ----------
    pieces : convex pieces (segments for volume-less limbs, boxes, prisms, mesh triangles…).
    spheres : (K, 4) array of ``[cx, cy, cz, radius]`` (metres).
    piece_links : name of the URDF link each piece belongs to (same order as ``pieces``).
    sphere_links : name of the URDF link of each sphere.
    under_approximation : how far (metres) the true geometry may reach beyond the pieces
        (e.g. a cylinder represented by its inscribed prism); checks of escape paths
        demand this much extra clearance.

    """

    pieces: tuple[ConvexPiece, ...] = ()
    spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    piece_links: tuple[str, ...] = ()
    sphere_links: tuple[str, ...] = ()
    under_approximation: float = 0.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(lo, hi)`` of all geometry (metres)."""
        pts = [p.vertices for p in self.pieces]
        if len(self.spheres):
            c, r = self.spheres[:, :3], self.spheres[:, 3:]
            pts += [c - r, c + r]
        if not pts:
            raise ValueError('the hand has no collision geometry')
        allp = np.concatenate(pts, axis=0)
        return allp.min(axis=0), allp.max(axis=0)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> 'HandGeometry':
        r = np.asarray(rotation, dtype=float)
        t = np.asarray(translation, dtype=float)
        sph = self.spheres.copy()
        if len(sph):
            sph[:, :3] = sph[:, :3] @ r.T + t
        return HandGeometry(tuple(p.transformed(r, t) for p in self.pieces), sph,
                            self.piece_links, self.sphere_links, self.under_approximation)


# --------------------------------------------------------------------------------------
# The Minkowski half-space test
# --------------------------------------------------------------------------------------

def minkowski_halfspaces(piece: ConvexPiece, part: ConvexPiece, rotation: np.ndarray):
    """
    Half-spaces ``n·x <= h`` whose intersection is the C-obstacle ``piece ⊕ (−R·part)``.

    Parameters
    ----------
    piece
        a convex robot piece, hand base frame.
    part
        a convex object part, object frame.
    rotation
        (3, 3) object orientation ``R``.

    Returns
    -------
    normals : (N, 3) unit normals; offsets : (N,) support values ``h`` (metres).
    The object's reference point ``x`` puts the part in contact or overlap with the piece
    iff ``normals @ x <= offsets`` holds row by row.

    """
    r = np.asarray(rotation, dtype=float)
    part_vertices = part.vertices @ r.T
    candidates = [piece.face_normals, part.face_normals @ r.T]
    if len(piece.edge_dirs) and len(part.edge_dirs):
        cross = np.cross(piece.edge_dirs[:, None, :],
                         (part.edge_dirs @ r.T)[None, :, :]).reshape(-1, 3)
        norms = np.linalg.norm(cross, axis=1)
        keep = norms > 1e-9
        candidates.append(cross[keep] / norms[keep, None])
    normals = np.concatenate(candidates, axis=0)
    normals = np.concatenate([normals, -normals], axis=0)
    offsets = np.max(normals @ piece.vertices.T, axis=1) + np.max(-normals @ part_vertices.T,
                                                                  axis=1)
    return normals, offsets


#: the six coordinate directions (+x, +y, +z, -x, -y, -z)
_AXES = np.concatenate([np.eye(3), -np.eye(3)])


class PairTable:
    """
    The half-spaces of every (piece, part) C-obstacle of a hand and an object at one rotation.

    Stacked (:func:`pair_halfspace_table`): rows ``starts[k]:ends[k]`` belong to pair ``k``
    (piece-major: pair ``k`` is piece ``k // n_parts``, part ``k % n_parts``). Each pair's rows are
    those of :func:`minkowski_halfspaces`, then the six axis directions (exact support values: the
    polytope's bounding box).  Rows that :func:`minkowski_halfspaces` drops (a degenerate edge
    cross product) have offset ``+inf``: they constrain nothing.
    """

    __slots__ = ('normals', 'offsets', 'starts', 'ends', 'n_parts')

    def __init__(self, normals, offsets, starts, n_parts):
        self.normals = normals
        self.offsets = offsets
        self.starts = starts
        self.ends = np.append(starts[1:], len(offsets)).astype(np.intp)[:len(starts)]
        self.n_parts = n_parts

    def pair(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        s, e = int(self.starts[k]), int(self.ends[k])
        return self.normals[s:e], self.offsets[s:e]

    def max_violation(self, x: np.ndarray) -> np.ndarray:
        """``max_rows (n·x − h)`` per pair: a lower bound on each pair's distance (m)."""
        return np.maximum.reduceat(self.normals @ x - self.offsets, self.starts)

    def segment_hits(self, xa: np.ndarray, xb: np.ndarray, grow: float = 0.0) -> bool:
        """
        Tell whether the segment ``[xa, xb]`` meets any pair's grown polytope.

        Does the segment ``[xa, xb]`` meet any pair's polytope with every half-space grown by
        ``grow`` (metres)?  Cyrus–Beck clipping for all pairs at once; a row parallel to the
        segment excludes it only when the segment lies outside it.
        """
        n, starts = self.normals, self.starts
        num = self.offsets + grow - n @ xa
        den = n @ (xb - xa)
        pos, neg = den > 1e-18, den < -1e-18
        with np.errstate(divide='ignore', invalid='ignore'):
            ratio = num / den
        t1 = np.minimum(np.minimum.reduceat(np.where(pos, ratio, np.inf), starts), 1.0)
        t0 = np.maximum(np.maximum.reduceat(np.where(neg, ratio, -np.inf), starts), 0.0)
        outside = np.logical_or.reduceat(~(pos | neg) & (num < 0), starts)
        return bool(np.any(~outside & (t0 <= t1 + 1e-12)))


def pair_halfspace_table(pieces, parts, rotation) -> PairTable:
    """
    Return the :class:`PairTable` of robot ``pieces`` and object ``parts`` at ``rotation``.

    Pieces with the same numbers of vertices, facets and edges (the segments of a hand's
    limbs, say) are computed together, as :func:`minkowski_halfspaces` would one by one.
    """
    r = np.asarray(rotation, dtype=float)
    n_parts = len(parts)
    groups: dict[tuple, list[int]] = {}
    for i, piece in enumerate(pieces):
        sig = (len(piece.vertices), len(piece.face_normals), len(piece.edge_dirs))
        groups.setdefault(sig, []).append(i)
    blocks: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    for j, part in enumerate(parts):
        pv = part.vertices @ r.T
        pf = part.face_normals @ r.T
        pe = part.edge_dirs @ r.T
        part_axes = np.max(-_AXES @ pv.T, axis=1)
        for idx in groups.values():
            v = np.stack([pieces[i].vertices for i in idx])          # (G, nv, 3)
            f = np.stack([pieces[i].face_normals for i in idx])      # (G, nf, 3)
            e = np.stack([pieces[i].edge_dirs for i in idx])         # (G, ne, 3)
            g = len(idx)
            cand = [f, np.broadcast_to(pf, (g, *pf.shape))]
            degenerate = np.zeros((g, f.shape[1] + pf.shape[0]), dtype=bool)
            if e.shape[1] and len(pe):
                cross = np.cross(e[:, :, None, :], pe[None, None, :, :]).reshape(g, -1, 3)
                norms = np.linalg.norm(cross, axis=2)
                bad = norms <= 1e-9
                cross = cross / np.where(bad, 1.0, norms)[:, :, None]
                cand.append(cross)
                degenerate = np.concatenate([degenerate, bad], axis=1)
            normals = np.concatenate(cand, axis=1)
            normals = np.concatenate([normals, -normals], axis=1)            # (G, K, 3)
            degenerate = np.concatenate([degenerate, degenerate], axis=1)
            offsets = (np.einsum('gkc,gvc->gkv', normals, v).max(axis=2)
                       + (-normals @ pv.T).max(axis=2))
            offsets[degenerate] = np.inf
            hax = (np.einsum('kc,gvc->gkv', _AXES, v).max(axis=2) + part_axes[None, :])
            for row, i in enumerate(idx):
                blocks[(i, j)] = (np.concatenate([normals[row], _AXES]),
                                  np.concatenate([offsets[row], hax[row]]))
    ns, hs, starts = [], [], []
    k = 0
    for i in range(len(pieces)):
        for j in range(n_parts):
            n, h = blocks[(i, j)]
            starts.append(k)
            k += len(h)
            ns.append(n)
            hs.append(h)
    if not ns:
        return PairTable(np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.intp), n_parts)
    return PairTable(np.concatenate(ns), np.concatenate(hs), np.asarray(starts, dtype=np.intp),
                     n_parts)


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance from each of ``points`` (P, 3) to the segment ``[a, b]``."""
    ab = np.asarray(b, float) - np.asarray(a, float)
    ap = np.asarray(points, float) - a
    denom = float(ab @ ab)
    t = np.clip(ap @ ab / denom, 0.0, 1.0) if denom > 0 else np.zeros(len(ap))
    return np.linalg.norm(ap - t[:, None] * ab, axis=1)


def point_triangle_distance(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """
    Distance from each point (P, 3) to each triangle (T, 3, 3): a (P, T) array.

    Closest-point computation of Ericson, *Real-Time Collision Detection*, §5.1.5,
    vectorised; exact up to rounding.
    """
    p = np.asarray(points, float)[:, None, :]
    a, b, c = (np.asarray(tris, float)[None, :, k, :] for k in range(3))
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    safe = np.where(np.abs(denom) > 1e-300, denom, 1.0)
    v = vb / safe
    w = vc / safe
    closest = a + ab * v[..., None] + ac * w[..., None]  # interior
    # edge regions

    def _edge(origin, direction, t):
        return origin + direction * np.clip(t, 0.0, 1.0)[..., None]

    def _tparam(dn, dd):
        return np.where(np.abs(dd) > 1e-300, dn / np.where(np.abs(dd) > 1e-300, dd, 1.0), 0.0)

    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    # Ericson tests the regions in the order a, b, ab, c, ac, bc, interior and returns at
    # the first that holds; apply them in reverse so that earlier tests win.
    closest = np.where(on_bc[..., None], _edge(b, c - b, _tparam(d4 - d3, (d4 - d3) + (d5 - d6))),
                       closest)
    closest = np.where(on_ac[..., None], _edge(a, ac, _tparam(d2, d2 - d6)), closest)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, closest)
    closest = np.where(on_ab[..., None], _edge(a, ab, _tparam(d1, d1 - d3)), closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, closest)
    # a degenerate (zero-area) triangle: fall back to its three edges
    degenerate = np.abs(denom) <= 1e-300
    dist = np.linalg.norm(p - closest, axis=-1)
    if np.any(degenerate):
        pts = np.asarray(points, float)
        for t in np.flatnonzero(degenerate.any(axis=0)):
            tri = np.asarray(tris, float)[t]
            e = np.minimum.reduce([point_segment_distance(pts, tri[i],
                                                          tri[(i + 1) % 3]) for i in range(3)])
            dist[:, t] = np.where(degenerate[:, t], e, dist[:, t])
    return dist


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum('...k,...k->...', u, v)


def point_piece_distance(points: np.ndarray, piece: ConvexPiece) -> np.ndarray:
    """Euclidean distance from each point (P, 3) to a convex piece (0 inside it)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    v = piece.vertices
    if len(v) == 1:
        return np.linalg.norm(pts - v[0], axis=1)
    if piece.is_segment:
        return point_segment_distance(pts, v[0], v[1])
    tris = piece_triangles(piece)
    dist = point_triangle_distance(pts, tris).min(axis=1)
    if len(piece.face_normals) > 2:  # a solid: points inside are at distance 0
        h = piece.support(piece.face_normals)
        inside = np.all(pts @ piece.face_normals.T <= h + 1e-15, axis=1)
        dist = np.where(inside, 0.0, dist)
    return dist


def piece_triangles(piece: ConvexPiece) -> np.ndarray:
    """
    Return a triangulation (T, 3, 3) of the boundary of a flat or solid convex piece.

    Each triangle wound counter-clockwise seen from outside (small solids without qhull: a fan over
    each facet of :func:`facet_normals`).
    """
    v = piece.vertices
    if len(piece.face_normals) == 2 and np.allclose(piece.face_normals[0], -piece.face_normals[1]):
        # flat convex polygon, vertices in hull order: a fan
        return np.stack([np.repeat(v[:1], len(v) - 2, axis=0), v[1:-1], v[2:]], axis=1)
    if len(v) > SMALL_HULL_POINTS:
        from scipy.spatial import ConvexHull

        return v[ConvexHull(v).simplices]
    scale = max(float(np.abs(v - v.mean(axis=0)).max()), _EPS)
    tris = []
    for n in facet_normals(v):
        d = v @ n
        ring = v[d >= d.max() - 1e-9 * scale]
        c = ring.mean(axis=0)
        u = ring[0] - c
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        order = np.argsort(np.arctan2((ring - c) @ w, (ring - c) @ u))
        ring = ring[order]
        tris.extend([ring[0], ring[i], ring[i + 1]] for i in range(1, len(ring) - 1))
    return np.array(tris, dtype=float).reshape(-1, 3, 3)


# ---------------------------------------------------------------------- sphere objects

class PieceSet:
    """
    The hand's convex pieces laid out for point-to-hand distances (sphere objects).

    :meth:`distances` is ``min over pieces of`` :func:`point_piece_distance`
    for many points: the same closest-point formulas on the same triangles (the pieces'
    :func:`piece_triangles`; solids are 0 inside their facet
    half-spaces), so only rounding differs.  A piece is skipped when the distance to its
    bounding box (a lower bound on the distance to it) exceeds the minimum found: that
    changes the work, never the value.  :meth:`raster` fills voxel grids from the same
    distances.  Compiled (``_kernels.point_distances`` / ``raster``) when available; the
    numpy code below is the fallback, bounded in memory by :data:`_POINT_PAIRS`.  Hand
    *spheres* are not included (callers add them).
    """

    def __init__(self, pieces):
        self.pieces = tuple(pieces)
        n = len(self.pieces)
        kinds = np.zeros(n, dtype=np.int64)
        tris: list[np.ndarray] = []
        normals: list[np.ndarray] = []
        offsets: list[np.ndarray] = []
        ts, hs = [0], [0]
        for k, p in enumerate(self.pieces):
            v = p.vertices
            if len(v) == 1:
                kinds[k] = 0
            elif p.is_segment:
                kinds[k] = 1
            else:
                if len(v) == 3 and len(p.face_normals) == 2:  # a flat triangle: its own fan
                    t = v[None]
                else:
                    t = piece_triangles(p)
                tris.append(np.asarray(t, dtype=float).reshape(-1, 9))
                if len(p.face_normals) > 2:
                    kinds[k] = 3
                    normals.append(np.asarray(p.face_normals, dtype=float))
                    offsets.append(p.support(p.face_normals))
                else:
                    kinds[k] = 2
            ts.append(ts[-1] + (len(tris[-1]) if kinds[k] >= 2 else 0))
            hs.append(hs[-1] + (len(normals[-1]) if kinds[k] == 3 else 0))
        self.kind = kinds
        self.v = np.ascontiguousarray(np.concatenate([p.vertices for p in self.pieces])
                                      if n else np.zeros((0, 3)), dtype=float)
        self.vs = np.concatenate([[0], np.cumsum([len(p.vertices) for p in self.pieces])]).astype(
            np.int64
        )
        self.t = np.ascontiguousarray(np.concatenate(tris) if tris else np.zeros((0, 9)))
        self.ts = np.asarray(ts, dtype=np.int64)
        self.hn = np.ascontiguousarray(np.concatenate(normals) if normals else np.zeros((0, 3)))
        self.hh = np.ascontiguousarray(np.concatenate(offsets) if offsets else np.zeros(0))
        self.hs = np.asarray(hs, dtype=np.int64)
        if n:  # bounding boxes (lo, hi) of the pieces, from their vertex rows
            lo = np.minimum.reduceat(self.v, self.vs[:-1], axis=0)
            hi = np.maximum.reduceat(self.v, self.vs[:-1], axis=0)
            self.box = np.ascontiguousarray(np.concatenate([lo, hi], axis=1))
        else:
            self.box = np.zeros((0, 6))
        self._args = (self.kind, self.v, self.vs, self.t, self.ts, self.hn, self.hh, self.hs,
                      self.box)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self._args))

    def distances(self, points) -> np.ndarray:
        """
        Distance (metres) from each of ``points`` (N, 3) to the nearest piece.

        (``inf`` without pieces).
        """
        pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        out = np.empty(len(pts))
        if _compiled is not None:
            _compiled.point_distances(*self._args, pts, out)
            return out
        if len(pts) > 16:  # many points: piece by piece, a bounded chunk of points at a time
            out[:] = np.inf
            for piece in self.pieces:
                step = max(1, _POINT_PAIRS // max(1, 2 * len(piece.vertices)))
                for s in range(0, len(pts), step):
                    np.minimum(out[s:s + step], point_piece_distance(pts[s:s + step], piece),
                               out=out[s:s + step])
            return out
        for i, p in enumerate(pts):
            gap = np.maximum(np.maximum(self.box[:, :3] - p, p - self.box[:, 3:]), 0.0)
            lower = np.sqrt(np.einsum('ij,ij->i', gap, gap))
            best = math.inf
            for k in np.argsort(lower):
                if lower[k] > best:
                    break
                best = min(best, float(point_piece_distance(p[None], self.pieces[k])[0]))
            out[i] = best
        return out

    def raster(self, grid, reach: float, thr: float, mode: int, out: np.ndarray) -> None:
        """
        Fill ``out`` over ``grid`` by one of three distance tests.

        Fill ``out`` over ``grid`` (a :class:`cage_ros.engine.cobstacle.VoxelGrid`):

        * mode 0: ``out`` (float64) ``= min(out, d)`` at the voxel centres within ``reach``
          of each piece's bounding box;
        * mode 1: ``out`` (bool) ``|= d <= thr`` at those centres (``reach >= thr``);
        * mode 2: ``out`` (bool) ``|=`` all eight corners of the voxel within ``thr`` of one
          piece (the inscribed-ball test, :func:`cage_ros.engine.certify.ball_blocked`).
        """
        h = float(grid.voxel_size)
        if _compiled is not None:
            buf = out if mode == 0 else out.view(np.uint8)
            _compiled.raster(*self._args, np.asarray(grid.origin, dtype=float), h,
                             np.asarray(grid.shape, dtype=np.int64), float(reach), float(thr),
                             int(mode), buf)
            return
        self._raster_numpy(grid, reach, thr, mode, out)

    def _raster_numpy(self, grid, reach, thr, mode, out) -> None:
        o, h = np.asarray(grid.origin, dtype=float), float(grid.voxel_size)
        shape = np.asarray(grid.shape)
        for k, piece in enumerate(self.pieces):
            lo, hi = self.box[k, :3], self.box[k, 3:]
            if mode == 2:
                a = np.clip(np.floor((lo - thr - o) / h).astype(int) - 1, 0, shape)
                b = np.clip(np.ceil((hi + thr - o) / h).astype(int) + 1, 0, shape)
                if np.any(b <= a):
                    continue
                axes = [o[i] + np.arange(a[i], b[i] + 1) * h for i in range(3)]
                inside = _lattice_within(axes, piece, thr)
                c = inside
                full = (c[:-1, :-1, :-1] & c[1:, :-1, :-1] & c[:-1, 1:, :-1] & c[:-1, :-1, 1:]
                        & c[1:, 1:, :-1] & c[1:, :-1, 1:] & c[:-1, 1:, 1:] & c[1:, 1:, 1:])
                out[a[0]:b[0], a[1]:b[1], a[2]:b[2]] |= full
                continue
            ranges = [grid.index_range(lo[i] - reach, hi[i] + reach, i) for i in range(3)]
            if any(p >= q for p, q in ranges):
                continue
            axes = [grid.axis_centres(i)[ranges[i][0]:ranges[i][1]] for i in range(3)]
            sl = tuple(slice(p, q) for p, q in ranges)
            if mode == 1:
                out[sl] |= _lattice_within(axes, piece, thr)
            else:
                np.minimum(out[sl], _lattice_distance(axes, piece), out=out[sl])


def _lattice_distance(axes, piece) -> np.ndarray:
    """
    Distances from the lattice ``axes[0] × axes[1] × axes[2]`` to ``piece``.

    Computed :data:`_POINT_PAIRS` (point, triangle) pairs at a time: the closest-point temporaries
    stay near 40 MiB whatever the lattice (issue 14: one call over a whole box at 1 mm voxels took
    gigabytes).
    """
    xs, ys, zs = axes
    shape = (len(xs), len(ys), len(zs))
    total = shape[0] * shape[1] * shape[2]
    step = max(1, _POINT_PAIRS // max(1, 2 * len(piece.vertices)))
    out = np.empty(total)
    for s in range(0, total, step):
        i, j, k = np.unravel_index(np.arange(s, min(total, s + step)), shape)
        pts = np.stack([xs[i], ys[j], zs[k]], axis=1)
        out[s:s + step] = point_piece_distance(pts, piece)
    return out.reshape(shape)


#: (point, triangle) pairs per numpy call of the fallback raster (about 600 bytes each)
_POINT_PAIRS = 1 << 16


def _lattice_within(axes, piece, thr) -> np.ndarray:
    return _lattice_distance(axes, piece) <= thr


_PIECE_SETS: 'OrderedDict[int, tuple]' = OrderedDict()
_PIECE_SETS_LOCK = threading.Lock()


def piece_set(hand: HandGeometry) -> PieceSet:
    """Return the :class:`PieceSet` of ``hand``'s pieces (a few are kept, by identity)."""
    key = id(hand)
    with _PIECE_SETS_LOCK:
        hit = _PIECE_SETS.get(key)
        if hit is not None and hit[0] is hand:
            _PIECE_SETS.move_to_end(key)
            return hit[1]
    s = PieceSet(hand.pieces)
    with _PIECE_SETS_LOCK:
        _PIECE_SETS[key] = (hand, s)
        while len(_PIECE_SETS) > 16:
            _PIECE_SETS.popitem(last=False)
    return s
