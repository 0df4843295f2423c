"""
Which points of a lattice lie within a distance of a convex piece: ``piece ⊕ ball``, exactly.

:func:`within_distance` decides ``d(p, piece) <= r`` for a whole lattice ``xs × ys × zs``
at once, up to rounding: the piece's half-spaces, its facet slabs and its edge capsules,
each tested directly — the per-piece reference of the compiled rasters the ball proofs use
(:meth:`cage_ros.engine.geometry.PieceSet.raster`; ``test_piece_distances`` compares them).
:func:`_piece_description` gives the half-spaces, facets and edges from the vertices alone
(small hulls without qhull: :func:`~cage_ros.engine.geometry.facet_normals`);
:func:`cage_ros.engine.refine.within_piece` uses it too.
"""

from __future__ import annotations

import numpy as np

from .geometry import ConvexPiece, facet_normals, hull_ring_2d


def _piece_description(piece: ConvexPiece):
    """
    Describe a convex piece with three or more vertices by half-spaces, facets and edges.

    ``(normals, offsets, facet normals, edges)`` of a convex piece with three or more vertices.

    Half-spaces whose intersection is exactly the piece, the normals of its facets (a flat polygon:
    its two sides) and its edges as vertex pairs (E, 2, 3).

    Computed from the vertices alone (convex hulls), not from the piece's stored normals,
    so that the exactness the ball test relies on does not depend on how the piece was
    built.
    """
    v = np.asarray(piece.vertices, float)
    centred = v - v.mean(axis=0)
    scale = max(float(np.abs(centred).max()), 1e-12)
    _, sv, vt = np.linalg.svd(centred / scale)
    if len(sv) < 3 or sv[2] <= 1e-9 * sv[0]:
        # flat: the polygon's ring from a 2-D hull, in-plane edge normals, both sides
        n = vt[2]
        uv = centred @ vt[:2].T
        ring_idx = hull_ring_2d(uv) if len(v) > 3 else np.arange(len(v))
        poly = v[ring_idx]
        ring = np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)
        inplane = np.cross(ring[:, 1] - ring[:, 0], n)
        inplane /= np.linalg.norm(inplane, axis=1, keepdims=True)
        sides = np.array([n, -n])
        normals = np.concatenate([sides, inplane, -inplane])
        offsets = np.max(normals @ v.T, axis=1)
        desc = (normals, offsets, sides, ring)
    else:
        normals = facet_normals(v)
        offsets = np.max(normals @ v.T, axis=1)
        on = (v @ normals.T) >= offsets[None, :] - 1e-9 * (scale + float(np.abs(v).max()))
        edges = []
        for i in range(len(v)):
            for j in range(i + 1, len(v)):
                if np.count_nonzero(on[i] & on[j]) >= 2:
                    edges.append((v[i], v[j]))
        desc = (normals, offsets, normals, np.array(edges).reshape(-1, 2, 3))
    return desc


def within_distance(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray, piece: ConvexPiece,
                    radius: float) -> np.ndarray:
    """
    Tell which points of a lattice lie within ``radius`` of a convex piece, exactly.

    ``d(p, piece) <= radius`` for each point ``p`` of the lattice ``xs × ys × zs``
    (a bool array of shape (len(xs), len(ys), len(zs))), exactly up to rounding.

    ``piece ⊕ ball`` is the union of the piece, the facet slabs (points whose projection on
    a facet's plane lies in the piece, at most ``radius`` from that plane) and the edge
    capsules; each is tested directly.
    """
    v = piece.vertices
    if len(v) == 1:
        return _capsule(xs, ys, zs, v[0], v[0], radius)
    if len(v) == 2:
        return _capsule(xs, ys, zs, v[0], v[1], radius)
    normals, offsets, facets, edges = _piece_description(piece)
    out = np.ones((len(xs), len(ys), len(zs)), dtype=bool)
    for n, hn in zip(normals, offsets):
        out &= _linear(xs, ys, zs, n, hn) <= 0.0
    for n, hn in zip(facets, np.max(facets @ v.T, axis=1)):
        s = _linear(xs, ys, zs, n, hn)
        cand = np.argwhere((np.abs(s) <= radius) & ~out)
        if len(cand) == 0:
            continue
        y = np.stack([xs[cand[:, 0]], ys[cand[:, 1]], zs[cand[:, 2]]], axis=1)
        y -= s[cand[:, 0], cand[:, 1], cand[:, 2], None] * n
        tol = 1e-12 * max(1.0, float(np.abs(offsets).max()))
        inside = np.all(y @ normals.T <= offsets + tol, axis=1)
        c = cand[inside]
        out[c[:, 0], c[:, 1], c[:, 2]] = True
    for a, b in edges:
        out |= _capsule(xs, ys, zs, a, b, radius)
    return out


def _linear(xs, ys, zs, n, h):
    """``n·p − h`` on the lattice (separable)."""
    return ((n[0] * xs - h)[:, None, None] + (n[1] * ys)[None, :, None]) + (n[2] * zs)[
        None, None, :
    ]


def _capsule(xs, ys, zs, a, b, radius):
    """``d(p, [a, b]) <= radius`` on the lattice ``xs × ys × zs``."""
    ab = np.asarray(b, float) - np.asarray(a, float)
    dx, dy, dz = xs - a[0], ys - a[1], zs - a[2]
    sq = (dx ** 2)[:, None, None] + (dy ** 2)[None, :, None] + (dz ** 2)[None, None, :]
    denom = float(ab @ ab)
    if denom <= 0:
        return sq <= radius * radius
    dot = ((ab[0] * dx)[:, None, None] + (ab[1] * dy)[None, :, None]) + (ab[2] * dz)[None, None, :]
    t = np.clip(dot / denom, 0.0, 1.0)
    # |p − a − t·ab|² = |p − a|² − 2t (p − a)·ab + t² |ab|²
    d2 = sq - t * (2.0 * dot - t * denom)
    return d2 <= radius * radius
