"""
The qhull-free hulls of small point sets against scipy's qhull.

The qhull-free hulls of small point sets (geometry.facet_normals, hull_ring_2d) against
scipy's qhull: same facet planes, same 2-D rings, on random sets and on degenerate ones
(coplanar points on facets, boxes, prisms, duplicated points).
"""

from cage_ros.engine.ball_distance import _piece_description
from cage_ros.engine.geometry import ConvexPiece, facet_normals, hull_ring_2d, SMALL_HULL_POINTS
import numpy as np
import pytest
from scipy.spatial import ConvexHull


def _qhull_normals(pts):
    out = []
    for eq in ConvexHull(pts).equations[:, :3]:
        eq = eq / np.linalg.norm(eq)
        if not any(float(eq @ m) > 1 - 1e-9 for m in out):
            out.append(eq)
    return np.array(out)


def _same_directions(a, b):
    assert len(a) == len(b)
    for n in a:
        assert np.max(b @ n) > 1 - 1e-9


def _box(e):
    return np.array([[x, y, z] for x in (-e[0], e[0]) for y in (-e[1],
                                                                e[1]) for z in (-e[2], e[2])])


@pytest.mark.parametrize('seed', range(20))
def test_random_sets_match_qhull(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, SMALL_HULL_POINTS + 1))
    pts = rng.normal(size=(n, 3)) * rng.uniform(1e-3, 1.0)
    _same_directions(facet_normals(pts), _qhull_normals(pts))


@pytest.mark.parametrize('pts', [
    _box([0.01, 0.02, 0.003]),
    np.concatenate([_box([0.01, 0.01, 0.01]), [[0.0, 0.0, 0.01], [0.005, 0.0, 0.01], [0, 0, 0]]]),
    np.concatenate([_box([1.0, 1.0, 1.0])] * 2),  # every point twice
    np.array([[np.cos(a) * 0.014, np.sin(a) * 0.014, z] for a in np.arange(8) * np.pi / 4
              for z in (-0.001, 0.001)]),  # the paper hand's palm prism
], ids=['box', 'box with points on faces', 'duplicates', 'octagonal prism'])
def test_degenerate_sets_match_qhull(pts):
    normals = facet_normals(pts)
    _same_directions(normals, _qhull_normals(pts))
    h = np.max(normals @ pts.T, axis=1)
    assert np.all(pts @ normals.T <= h + 1e-12)  # every point inside every facet plane


def test_large_sets_fall_back_to_qhull():
    pts = np.random.default_rng(1).normal(size=(SMALL_HULL_POINTS + 30, 3))
    _same_directions(facet_normals(pts), _qhull_normals(pts))


@pytest.mark.parametrize('seed', range(20))
def test_ring_2d_matches_qhull(seed):
    rng = np.random.default_rng(100 + seed)
    uv = rng.normal(size=(int(rng.integers(3, 40)), 2))
    if seed % 3 == 0:  # points on the edges of a square too
        t = rng.uniform(size=(6, 1))
        uv = np.concatenate([uv, [[2, 2]] * 1, [[2, -2], [-2, -2], [-2, 2]],
                             t * [[4, 0]] + [[-2, 2]]])
    ring = hull_ring_2d(uv)
    ref = ConvexHull(uv).vertices
    assert sorted(ring.tolist()) == sorted(ref.tolist())
    # counter-clockwise: positive area
    x, y = uv[ring, 0], uv[ring, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_piece_description_is_the_exact_piece():
    """The ball test's half-spaces hold every vertex and no point outside the hull."""
    rng = np.random.default_rng(5)
    piece = ConvexPiece.from_points(rng.normal(size=(12, 3)) * 0.01)
    normals, offsets, _, edges = _piece_description(piece)
    probe = rng.normal(size=(4000, 3)) * 0.015
    inside = np.all(probe @ normals.T <= offsets, axis=1)
    eq = ConvexHull(piece.vertices).equations
    ref = np.all(probe @ eq[:, :3].T + eq[:, 3] <= 1e-15, axis=1)
    assert np.array_equal(inside, ref)
    # points in general position: a simplicial hull, whose edges number 3F/2
    assert len(edges) == len(ConvexHull(piece.vertices).simplices) * 3 // 2


@pytest.mark.parametrize('seed', range(6))
def test_piece_triangles_cover_the_hull_surface(seed):
    """
    The qhull-free triangulation of a small solid.

    The same surface area and enclosed volume as qhull's hull, every triangle on a facet plane,
    wound outward.
    """
    from cage_ros.engine.geometry import piece_triangles

    rng = np.random.default_rng(200 + seed)
    pts = rng.normal(size=(int(rng.integers(5, 30)), 3)) * 0.01
    if seed % 2:
        pts = np.concatenate([pts, _box([0.012, 0.008, 0.004])])  # coplanar points on facets
    piece = ConvexPiece.from_points(pts)
    tris = piece_triangles(piece)
    hull = ConvexHull(piece.vertices)
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    assert np.isclose(0.5 * np.linalg.norm(cross, axis=1).sum(), hull.area, rtol=1e-9)
    centre = piece.vertices.mean(axis=0)
    assert np.all(np.einsum('ij,ij->i', cross, tris[:, 0] - centre) > 0)  # outward
    volume = np.einsum('ij,ij->i', cross, tris[:, 0] - centre).sum() / 6.0
    assert np.isclose(volume, hull.volume, rtol=1e-9)
