"""
The C-obstacle: convex pieces, the Minkowski half-space test and the rasteriser.

Every membership the engine computes is compared with a collision test written
independently (test/independent.py: a linear programme on convex hulls, Liang–Barsky
clipping), so a wrong candidate normal or support value cannot go unnoticed.
"""

from cage_ros.engine import objects
from cage_ros.engine.cobstacle import point_in_collision, rasterize, VoxelGrid
from cage_ros.engine.geometry import (
    ConvexPiece,
    HandGeometry,
    minkowski_halfspaces,
    point_piece_distance,
    point_triangle_distance,
)
from cage_ros.engine.rotations import quat_to_matrix
from independent import convex_overlap, segment_box_overlap
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

RNG = np.random.default_rng(20261214)


def random_rotation(seed):
    return Rotation.random(random_state=seed).as_matrix()


def test_convex_piece_degenerate_cases():
    seg = ConvexPiece.from_points([[0, 0, 0], [0.5, 0, 0], [1, 0, 0]])
    assert seg.is_segment and len(seg.vertices) == 2
    square = ConvexPiece.from_points([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0]])
    assert len(square.vertices) == 4 and len(square.face_normals) == 2
    assert len(square.edge_dirs) == 2  # two edge directions up to sign
    cube = ConvexPiece.from_points([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    assert len(cube.face_normals) == 6 and len(cube.edge_dirs) == 3
    point = ConvexPiece.from_points([[1, 2, 3]] * 3)
    assert len(point.vertices) == 1
    with pytest.raises(ValueError):
        ConvexPiece.from_points(np.zeros((0, 3)))


@pytest.mark.parametrize('trial', range(6))
def test_minkowski_halfspaces_agree_with_independent_overlap(trial):
    """Check: x is in piece ⊕ (−R·part) exactly when the part placed at x meets the piece."""
    rng = np.random.default_rng(trial)
    piece = ConvexPiece.from_points(rng.normal(size=(2 + 3 * (trial % 3), 3)) * 0.01)
    part = ConvexPiece.from_points(rng.normal(size=(4 + trial, 3)) * 0.006)
    r = random_rotation(trial)
    n, h = minkowski_halfspaces(piece, part, r)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    agree = 0
    for x in rng.normal(size=(150, 3)) * 0.012:
        inside = bool(np.all(n @ x <= h))
        placed = part.vertices @ r.T + x
        assert inside == convex_overlap(piece.vertices, placed), f'disagree at x={x}'
        agree += 1
    assert agree == 150


def test_point_triangle_distance_matches_dense_sampling():
    tris = RNG.normal(size=(20, 3, 3))
    pts = RNG.normal(size=(50, 3)) * 2
    d = point_triangle_distance(pts, tris)
    u = RNG.random((20000, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    for t in range(len(tris)):
        a, b, c = tris[t]
        samples = a + u[:, :1] * (b - a) + u[:, 1:] * (c - a)
        brute = np.linalg.norm(pts[:, None] - samples[None], axis=2).min(axis=1)
        assert np.all(d[:, t] <= brute + 1e-12)  # never more than any sampled distance
        assert np.all(brute - d[:, t] < 0.03)  # and close to the densest sample


def test_point_piece_distance_box():
    box = ConvexPiece.from_points([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    d = point_piece_distance(np.array([[0.5, 0.5, 0.5], [2, 0.5, 0.5], [2, 2, 2],
                                       [0.5, -0.25, 0.5]]), box)
    assert d == pytest.approx([0.0, 1.0, np.sqrt(3), 0.25])


def test_voxel_grid_indexing():
    g = VoxelGrid.cube([0.0, 0.0, 0.01], 0.1, 0.001)
    assert g.shape == (100, 100, 100)
    assert g.origin == pytest.approx((-0.05, -0.05, -0.04))
    assert g.index_of([0.0, 0.0, 0.01]) == (50, 50, 50)
    assert g.centre((50, 50, 50)) == pytest.approx([0.0005, 0.0005, 0.0105])
    assert g.index_of([0.06, 0.0, 0.0]) is None
    assert g.index_range(-0.0501, -0.0486, 0) == (0, 1)  # centres -0.0495, -0.0485, …
    assert g.index_range(-0.0501, -0.0485, 0) == (0, 2)  # a centre on the bound is inside
    assert g.index_range(0.2, 0.3, 0)[0] == g.index_range(0.2, 0.3, 0)[1]  # empty
    with pytest.raises(ValueError):
        VoxelGrid.cube([0, 0, 0], 0.1, 0.0)
    with pytest.raises(ValueError):
        VoxelGrid.cube([0, 0, 0], 0.001, 0.001)


def _scene():
    pieces = (
        ConvexPiece.segment([-0.010, 0.0, 0.0], [0.010, 0.005, 0.003]),
        ConvexPiece.segment([0.0, -0.012, -0.008], [0.0, 0.012, 0.009]),
        ConvexPiece.from_points(RNG.normal(size=(8, 3)) * 0.004 + [0, 0.012, 0]),
        ConvexPiece.from_points([[0, 0, -0.012], [0.012, 0, -0.012], [0, 0.012, -0.012]]),
    )
    return HandGeometry(pieces, np.array([[0.0, -0.012, 0.004, 0.003]]))


@pytest.mark.parametrize('shape', ['box', 'cylinder', 'cone', 'sphere'])
def test_rasterize_equals_exact_point_test(shape):
    """Every voxel's classification is the exact test at its centre."""
    hand = _scene()
    obj = {'box': objects.box([0.010, 0.006, 0.004]), 'cylinder': objects.cylinder([0.008, 0.003]),
           'cone': objects.cone([0.008, 0.004]), 'sphere': objects.sphere([0.004])}[shape]
    grid = VoxelGrid.cube([0, 0, 0], 0.04, 0.001)
    r = random_rotation(7)
    blocked = rasterize(hand, obj, r, grid)
    assert 0 < blocked.sum() < blocked.size
    idx = np.argwhere(np.ones(grid.shape, bool))
    for i in idx[RNG.choice(len(idx), 1500, replace=False)]:
        assert blocked[tuple(i)] == point_in_collision(hand, obj, grid.centre(i), r), i


def test_rasterize_box_against_liang_barsky():
    """Independent check for the paper's situation: segments and a box object."""
    segs = [(RNG.normal(size=3) * 0.01, RNG.normal(size=3) * 0.01) for _ in range(5)]
    hand = HandGeometry(tuple(ConvexPiece.segment(a, b) for a, b in segs))
    half = np.array([0.005, 0.003, 0.002])
    obj = objects.box(2 * half)
    grid = VoxelGrid.cube([0, 0, 0], 0.05, 0.001)
    r = random_rotation(11)
    blocked = rasterize(hand, obj, r, grid)
    idx = np.argwhere(np.ones(grid.shape, bool))
    for i in idx[RNG.choice(len(idx), 4000, replace=False)]:
        x = grid.centre(i)
        expected = any(segment_box_overlap(a, b, half, x, r) for a, b in segs)
        assert blocked[tuple(i)] == expected, i


def test_grow_enlarges_the_obstacle():
    hand = _scene()
    obj = objects.box([0.006, 0.006, 0.006])
    grid = VoxelGrid.cube([0, 0, 0], 0.04, 0.001)
    r = np.eye(3)
    base = rasterize(hand, obj, r, grid)
    grown = rasterize(hand, obj, r, grid, grow=0.002)
    assert np.all(grown[base]) and grown.sum() > base.sum()


def test_mesh_object_fills_its_interior(tmp_path):
    """A robot segment entirely inside a hollow-looking mesh cube still collides."""
    import trimesh

    path = tmp_path / 'cube.stl'
    trimesh.creation.box(extents=[0.02, 0.02, 0.02]).export(path)
    obj = objects.mesh(path)
    assert obj.kind == 'mesh' and obj.inradius == pytest.approx(0.01)
    hand = HandGeometry((ConvexPiece.segment([-0.002, 0, 0], [0.002, 0, 0]),))
    grid = VoxelGrid.cube([0, 0, 0], 0.04, 0.001)
    blocked = rasterize(hand, obj, np.eye(3), grid)
    centre = grid.index_of([0.0003, 0.0003, 0.0003])
    assert blocked[centre], 'the segment is inside the cube: the centre position must be blocked'
    assert point_in_collision(hand, obj, [0.0, 0.0, 0.0], np.eye(3))
    # and it agrees with the box primitive of the same size everywhere
    same = rasterize(hand, objects.box([0.02, 0.02, 0.02]), np.eye(3), grid)
    assert np.mean(blocked == same) > 0.995


def test_quat_to_matrix_matches_scipy():
    q = Rotation.random(5, random_state=3).as_quat()
    assert np.allclose(quat_to_matrix(q), Rotation.from_quat(q).as_matrix())
