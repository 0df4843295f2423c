"""
Point-to-hand distances for sphere objects (cage_ros.engine.geometry.PieceSet, issue 14).

The compiled kernel and its numpy fallback against the per-piece reference code they replace
(geometry.point_piece_distance piece by piece), on random pieces of every kind and random points.
The clearance of a sphere, its collision test, its C-obstacle raster, the planner's clearance field
and the inscribed-ball raster are each compared with the reference loop they used to be.
"""

from cage_ros.engine import clearance, geometry, objects
from cage_ros.engine.ball_distance import within_distance
from cage_ros.engine.certify import ball_blocked
from cage_ros.engine.cobstacle import box_slices, point_in_collision, rasterize, VoxelGrid
from cage_ros.engine.escape import _clearance, clearance_field
from cage_ros.engine.geometry import (
    ConvexPiece,
    HandGeometry,
    minkowski_halfspaces,
    piece_set,
    PieceSet,
    point_piece_distance,
)
from cage_ros.engine.rotations import quat_to_matrix
import numpy as np
import pytest


def random_pieces(rng, n=6):
    """Solids, flat polygons, triangles, segments, points and a zero-area triangle."""
    out = []
    for _ in range(n):
        c = rng.normal(size=3) * 0.03
        out.append(ConvexPiece.from_points(c + rng.normal(size=(8, 3)) * 0.01))             # solid
        out.append(ConvexPiece.from_points(c + rng.normal(size=(3,
                                                                3)) * 0.01))             # triangle
        plane = rng.normal(size=(2, 3))
        out.append(ConvexPiece.from_points(c + rng.normal(size=(6,
                                                                2)) @ plane * 0.01))     # polygon
        out.append(ConvexPiece.segment(c,
                                       c + rng.normal(size=3) * 0.02))                   # segment
    out.append(ConvexPiece.from_points([[0.01, 0.0, 0.0]]))                                 # point
    a = np.array([0.0, 0.02, 0.0])
    out.append(ConvexPiece(np.array([a, a + [0.01, 0, 0],
                                     a + [0.02, 0, 0]]),               # zero area
                           np.array([[0, 0, 1.0], [0, 0, -1.0]]), np.array([[1.0, 0, 0]])))
    return out


def reference_distances(pieces, pts):
    return np.min([point_piece_distance(pts, p) for p in pieces], axis=0)


@pytest.fixture(params=['compiled', 'numpy'])
def backend(request, monkeypatch):
    if request.param == 'numpy':
        monkeypatch.setattr(geometry, '_compiled', None)
        monkeypatch.setattr(clearance, '_compiled', None)
    else:
        assert geometry._compiled is not None, 'the C kernel is not built (make setup)'
    return request.param


@pytest.mark.parametrize('seed', range(3))
def test_distances_match_the_per_piece_reference(seed, backend):
    rng = np.random.default_rng(seed)
    pieces = random_pieces(rng)
    pts = rng.normal(size=(300, 3)) * 0.04
    pts[:20] = [p.vertices.mean(axis=0) for p in pieces[:20]]  # inside solids, on polygons
    ref = reference_distances(pieces, pts)
    few = PieceSet(pieces).distances(pts[:10])  # the few-points path
    many = PieceSet(pieces).distances(pts)      # the many-points path
    assert np.max(np.abs(many - ref)) <= 1e-12
    assert np.max(np.abs(few - ref[:10])) <= 1e-12
    assert np.any(ref == 0.0) and np.all(many[ref == 0.0] <= 1e-12)


def _hand(seed):
    rng = np.random.default_rng(100 + seed)
    spheres = np.array([[0.0, 0.0, 0.06, 0.008]])
    return HandGeometry(tuple(random_pieces(rng, 4)), spheres, under_approximation=0.0)


@pytest.mark.parametrize('seed', range(3))
def test_sphere_clearance_and_collision_match_the_reference(seed, backend):
    hand = _hand(seed)
    rng = np.random.default_rng(seed)
    r = 0.006
    sphere = objects.from_name('sphere', [r])
    for x in rng.normal(size=(60, 3)) * 0.04:
        d = reference_distances(hand.pieces, x[None])[0]
        ds = float(np.min(np.linalg.norm(hand.spheres[:, :3] - x, axis=1) - hand.spheres[:, 3]))
        expect = min(d, ds) - r
        assert _clearance(hand, sphere, x, np.eye(3)) == pytest.approx(expect, abs=1e-12)
        assert point_in_collision(hand, sphere, x, np.eye(3)) == (min(d, ds) <= r)


def test_sphere_raster_matches_the_per_piece_reference(backend):
    hand = _hand(0)
    r = 0.005
    grid = VoxelGrid.cube([0, 0, 0], 0.14, 0.004)
    got = rasterize(hand, objects.from_name('sphere', [r]), np.eye(3), grid)
    ref = np.zeros(grid.shape, dtype=bool)
    near = np.zeros(grid.shape, dtype=bool)  # voxels whose verdict rounding could flip
    for piece in hand.pieces:  # the code rasterize used before issue 14
        sl, pts = box_slices(grid, piece.vertices.min(axis=0) - r, piece.vertices.max(axis=0) + r)
        if sl is None:
            continue
        d = point_piece_distance(pts, piece).reshape(ref[sl].shape)
        ref[sl] |= d <= r
        near[sl] |= np.abs(d - r) < 1e-12
    for s in hand.spheres:
        sl, pts = box_slices(grid, s[:3] - s[3] - r, s[:3] + s[3] + r)
        ref[sl] |= (np.linalg.norm(pts - s[:3], axis=1) <= s[3] + r).reshape(ref[sl].shape)
    assert ref.sum() > 100
    assert np.array_equal(got & ~near, ref & ~near)


def test_clearance_field_of_a_sphere_is_the_exact_clearance(backend):
    hand = _hand(1)
    r, cap = 0.004, 0.01
    grid = VoxelGrid.cube([0, 0, 0], 0.12, 0.004)
    f = clearance_field(hand, objects.from_name('sphere', [r]), np.eye(3), grid, cap)
    _, pts = box_slices(grid, np.asarray(grid.origin), grid.upper)
    d = reference_distances(hand.pieces, pts)
    d = np.minimum(d, np.min(np.linalg.norm(pts[:, None] - hand.spheres[None, :, :3], axis=2)
                             - hand.spheres[None, :, 3], axis=1))
    assert np.max(np.abs(f.reshape(-1) - np.minimum(d - r, cap))) <= 1e-12


def test_ball_raster_matches_the_corner_test_it_replaced(backend):
    hand = HandGeometry(_hand(2).pieces)
    radius = 0.006
    grid = VoxelGrid((-0.08, -0.08, -0.08), 0.003, (54, 54, 54))
    got = ball_blocked(hand, radius, grid)
    r = radius - 1e-9
    ref = np.zeros(grid.shape, dtype=bool)
    o, h, shape = np.asarray(grid.origin), grid.voxel_size, np.asarray(grid.shape)
    for piece in hand.pieces:  # certify.ball_blocked before issue 14
        a = np.clip(np.floor((piece.vertices.min(axis=0) - r - o) / h).astype(int) - 1, 0, shape)
        b = np.clip(np.ceil((piece.vertices.max(axis=0) + r - o) / h).astype(int) + 1, 0, shape)
        if np.any(b <= a):
            continue
        c = within_distance(*(o[k] + np.arange(a[k], b[k] + 1) * h for k in range(3)), piece, r)
        ref[a[0]:b[0], a[1]:b[1], a[2]:b[2]] |= (
            c[:-1, :-1, :-1] & c[1:, :-1, :-1] & c[:-1, 1:, :-1] & c[:-1, :-1, 1:]
            & c[1:, 1:, :-1] & c[1:, :-1, 1:] & c[:-1, 1:, 1:] & c[1:, 1:, 1:])
    assert ref.sum() > 50
    assert np.array_equal(got, ref)


@pytest.mark.parametrize('seed', range(2))
def test_polytope_collision_test_matches_the_pair_loop(seed):
    """
    point_in_collision for polytope objects.

    The exact pair test only for the pieces whose C-obstacle's bounding box holds x; compared with
    the loop over every pair it replaced.
    """
    rng = np.random.default_rng(seed)
    hand = HandGeometry(tuple(random_pieces(rng, 5)))
    box = objects.from_name('box', [0.02, 0.01, 0.015])
    hits = 0
    for x in rng.normal(size=(80, 3)) * 0.04:
        rot = quat_to_matrix(_unit(rng))
        ref = any(np.all(n @ x <= h) for piece in hand.pieces for part in box.parts
                  for n, h in [minkowski_halfspaces(piece, part, rot)])
        hits += ref
        assert point_in_collision(hand, box, x, rot) == ref
    assert 5 < hits < 75


def _unit(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_piece_set_is_cached_by_hand():
    hand = _hand(0)
    assert piece_set(hand) is piece_set(hand)
    assert piece_set(HandGeometry(hand.pieces)) is not piece_set(hand)


@pytest.mark.parametrize('kind, dims', [('box', [0.02, 0.01, 0.015]), ('cylinder', [0.01, 0.02])])
def test_polytope_raster_compiled_matches_the_numpy_one(kind, dims, monkeypatch):
    """
    cobstacle.rasterize of a polytope object.

    The compiled column intervals (_kernels.polytope_intervals) and the numpy code per pair give
    the same voxels.
    """
    rng = np.random.default_rng(7)
    hand = HandGeometry(tuple(random_pieces(rng, 8)), np.array([[0, 0, 0.05, 0.01]]))
    grid = VoxelGrid.cube([0, 0, 0], 0.15, 0.003)
    obj = objects.from_name(kind, dims)
    for _ in range(3):
        rot = quat_to_matrix(_unit(rng))
        for grow in (0.0, 0.002):
            compiled = rasterize(hand, obj, rot, grid, grow)
            with monkeypatch.context() as m:
                m.setattr(geometry, '_compiled', None)
                m.setattr(clearance, '_compiled', None)
                reference = rasterize(hand, obj, rot, grid, grow)
            assert reference.sum() > 1000
            assert np.array_equal(compiled, reference)
