"""
Local refinement for CAGED proofs (cage_ros.engine.refine): the refined inscribed-ball test.

* the fine cells it blocks really collide: dense random configurations inside them (any
  orientation) overlap the hand by the exact ``cobstacle.point_in_collision``, and the
  corners are within the radius by the independent oracle's distances;
* the mixed coarse/fine linking equals a labelling of the whole box at the fine voxels;
* analytic cases: a wire-frame cube cage holds a ball of radius just above half its edge,
  not one just below; the paper hand's cubes on both sides of the critical edge;
* invariance: moving the hand and the start by whole voxels does not change the answer.
"""

import math

from cage_ros.engine import objects
from cage_ros.engine.certify import ball_blocked, ball_grid
from cage_ros.engine.cobstacle import point_in_collision, VoxelGrid
from cage_ros.engine.connectivity import summarize
from cage_ros.engine.geometry import ConvexPiece, HandGeometry
from cage_ros.engine.query import check_cage
from cage_ros.engine.refine import (
    choose_patch,
    fine_ball_blocked,
    mixed_components,
    refined_ball_proof,
    within_piece,
)
from cage_ros.engine.result import GridSpec, Verdict
from cage_ros.engine.rotations import quat_to_matrix, random_quaternions
from cage_ros.model.hand import Hand
import numpy as np
import pytest

START = np.array([0.0, 0.0, 0.015])
LINK2_RADIUS = 0.014 + 0.012 * math.cos(math.radians(50))
GAP = 2 * LINK2_RADIUS * math.sin(math.pi / 8)  # the paper hand's widest gap, 16.62 mm


@pytest.fixture(scope='module')
def paper():
    return Hand.paper().geometry()


def _patch_box(patch, shape):
    idx = np.argwhere(patch)
    lo = np.maximum(idx.min(axis=0) - 1, 0)
    hi = np.minimum(idx.max(axis=0) + 2, np.asarray(shape))
    return lo, hi


def test_refined_blocked_cells_really_collide(paper):
    """
    Brute force.

    Configurations sampled densely inside fine cells the test blocks (random positions in the cell,
    random orientations) all overlap the hand (exact test).
    """
    from escape_oracle import _dist_to_segments, paper_hand_scene

    cube = objects.box([0.0169] * 3)
    grid = ball_grid(paper, START, 0.001)
    blocked = ball_blocked(paper, cube.inradius, grid)
    patch = choose_patch(paper, grid, ~blocked, cube.inradius)
    assert patch.sum() > 100
    lo, hi = _patch_box(patch, grid.shape)
    m = 4
    fine = fine_ball_blocked(paper, cube.inradius, grid, patch, m, lo, hi)
    cells = np.argwhere(fine)
    assert len(cells) > 1000
    rng = np.random.default_rng(5)
    # the blocked fine cells next to free ones are the ones that matter: sample those first
    from scipy.ndimage import binary_dilation

    rim = np.argwhere(fine & binary_dilation(~fine & np.repeat(np.repeat(np.repeat(
        patch[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], m, 0), m, 1), m, 2)))
    sample = np.concatenate([rim[rng.choice(len(rim), 120, replace=False)],
                             cells[rng.choice(len(cells), 40, replace=False)]])
    hf = grid.voxel_size / m
    origin = np.asarray(grid.origin) + lo * grid.voxel_size
    scene = paper_hand_scene()
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    for cell in sample:
        low = origin + cell * hf
        for x in low + rng.random((6, 3)) * hf:
            for q in random_quaternions(3, rng):
                assert point_in_collision(paper, cube, x, quat_to_matrix(q)), (cell, x, q)
        for p in low + corners * hf:  # corners within the radius of a limb (oracle's distances)
            d = float(_dist_to_segments(p, scene.seg_a, scene.seg_b).min())
            if d > cube.inradius:  # or of the palm (octagon x [-1, 1] mm, below the limbs)
                assert (
                    abs(p[2]) - 0.001 <= cube.inradius
                    and math.hypot(p[0], p[1]) <= 0.014 + cube.inradius
                )
            else:
                assert d <= cube.inradius + 1e-9


def test_within_piece_matches_exact_distances(paper):
    from cage_ros.engine.geometry import point_piece_distance

    rng = np.random.default_rng(3)
    palm = max(paper.pieces, key=lambda p: len(p.vertices))
    pts = rng.uniform(-0.03, 0.03, (4000, 3)) * [1, 1, 0.5]
    for radius in (0.002, 0.0085):
        exact = point_piece_distance(pts, palm) <= radius
        assert np.array_equal(within_piece(pts, palm, radius), exact)


@pytest.mark.parametrize('seed', range(6))
def test_mixed_linking_equals_a_full_fine_labelling(seed):
    """
    Random coarse masks, patches and fine masks.

    The start's cell is enclosed by the mixed linking iff it is enclosed in the whole box labelled
    at the fine voxels (coarse cells up-sampled).
    """
    rng = np.random.default_rng(seed)
    shape = (9, 8, 7)
    m = 2 + seed % 3
    blocked = rng.random(shape) < 0.45
    patch = (rng.random(shape) < 0.5) & ~blocked
    patch[0] = patch[-1] = patch[:, 0] = patch[:, -1] = patch[:, :, 0] = patch[:, :, -1] = False
    if not patch.any():
        patch[4, 4, 3], blocked[4, 4, 3] = True, False
    lo, hi = _patch_box(patch, shape)
    fshape = tuple((hi - lo) * m)
    fine = rng.random(fshape) < 0.5
    fine &= np.repeat(np.repeat(np.repeat(patch[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], m, 0),
                                m, 1), m, 2)
    coarse, labels, fine_root, coarse_root, inf_root = mixed_components(blocked, patch, m, fine,
                                                                        lo, hi)
    # reference: everything at the fine voxels
    full = np.repeat(np.repeat(np.repeat(blocked, m, 0), m, 1), m, 2)
    full[lo[0] * m:hi[0] * m, lo[1] * m:hi[1] * m, lo[2] * m:hi[2] * m] |= fine
    ref = summarize(full)
    free_fine = np.argwhere(~full)
    for p in free_fine[rng.choice(len(free_fine), min(200, len(free_fine)), replace=False)]:
        bounded_ref = ref.label_at(np.array([np.ravel_multi_index(p, full.shape)]))[0] >= 0
        c = p // m
        if np.all(c >= lo) and np.all(c < hi):
            root = fine_root[labels[tuple(p - lo * m)]]
        else:
            lab = coarse.label_at(np.array([np.ravel_multi_index(c, shape)]))[0]
            root = inf_root if lab < 0 else coarse_root[lab]
        assert bounded_ref == (root != inf_root), (seed, p)


def _wire_cube(edge: float, centre=(0.0, 0.0, 0.0)) -> HandGeometry:
    c = np.asarray(centre, float)
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * edge / 2 + c
    segs = [(i, j) for i in range(8) for j in range(i + 1, 8)
            if np.count_nonzero(v[i] != v[j]) == 1]
    return HandGeometry(tuple(ConvexPiece.segment(v[i], v[j]) for i, j in segs))


@pytest.mark.parametrize('offset, caged', [(+0.00015, True), (-0.0001, False), (-0.0002, False)])
def test_wire_cube_cage_holds_a_ball_just_larger_than_its_faces(offset, caged):
    """
    A ball through a square face: only the refined test proves it just above L/2.

    A ball passes a square face of edge L iff its radius is below L/2 (the face centre is
    L/2 from the edges); just above, only the refined test proves it at 1 mm voxels.
    """
    edge = 0.0203
    hand = _wire_cube(edge, centre=(0.0003, -0.0001, 0.0002))
    radius = edge / 2 + offset
    x0 = np.array([0.0003, -0.0001, 0.0002])
    grid = ball_grid(hand, x0, 0.001)
    blocked = ball_blocked(hand, radius, grid)
    coarse = summarize(blocked)
    start = grid.index_of(x0)
    assert coarse.label_at(np.array([np.ravel_multi_index(start,
                                                          grid.shape)]))[0] < 0  # coarse: open
    out = refined_ball_proof(hand, radius, grid, blocked, x0, 4)
    assert out.proved == caged, out.note
    if caged:
        assert out.volume > 0 and len(out.caged_centres)


def test_paper_cubes_on_both_sides_of_the_critical_edge(paper):
    """0.3 mm above the gap: caged by the refined test; below the gap (truly escaping): never."""
    grid = ball_grid(paper, START, 0.001)
    for edge, caged in ((GAP + 0.0003, True), (GAP - 0.0003, False), (0.0163, False)):
        cube = objects.box([edge] * 3)
        blocked = ball_blocked(paper, cube.inradius, grid)
        out = refined_ball_proof(paper, cube.inradius, grid, blocked, START, 4)
        assert out.proved == caged, (edge, out.note)


def test_translation_by_whole_voxels_keeps_the_answer(paper):
    h = 0.001
    shift = np.array([3, -2, 5]) * h
    moved = paper.transformed(np.eye(3), shift)
    cube = objects.box([GAP + 0.0003] * 3)
    a_grid = ball_grid(paper, START, h)
    b_grid = VoxelGrid(tuple(np.asarray(a_grid.origin) + shift), h, a_grid.shape)
    a = refined_ball_proof(paper, cube.inradius, a_grid,
                           ball_blocked(paper, cube.inradius, a_grid),
                           START, 4)
    b = refined_ball_proof(moved, cube.inradius, b_grid,
                           ball_blocked(moved, cube.inradius, b_grid),
                           START + shift, 4)
    assert a.proved and b.proved
    assert a.patch_voxels == b.patch_voxels
    assert abs(a.volume - b.volume) <= 1e-3 * a.volume


def test_certified_mode_proves_the_near_threshold_cube(paper):
    cube = objects.box([GAP + 0.0003] * 3)
    r = check_cage(paper, cube, START, [0, 0, 0, 1],
                   grid=GridSpec(voxel_size=0.001, orientations=4608),
                   mode='certified', time_budget=60.0)
    assert r.verdict == Verdict.CAGED and r.certified, r.detail
    assert 'refined' in r.detail
