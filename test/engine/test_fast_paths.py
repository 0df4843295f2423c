"""
The engine's fast paths give the same answers as the slow ones they replace.

* :class:`cage_ros.engine.geometry.PairTable` (all (piece, part) half-spaces of one rotation,
  stacked and computed group-wise) against :func:`cage_ros.engine.escape.pair_halfspaces` pair
  by pair, and its vectorised segment test against the per-pair Cyrus–Beck test;
* the lazy :class:`cage_ros.engine.nominal.SliceStore` against the full evaluation, and the
  breadth-first chain search on it against the search on all slices;
* the straight-exit shortcut: its paths pass the independent oracle, and it finds none
  where the object is caged;
* certified ESCAPES of the paper's 15 mm cube evaluates only part of the orientation grid
  (the search is lazy), at every grid size.
"""

import math

from cage_ros.engine import objects, orientations
from cage_ros.engine.clearance import pair_table
from cage_ros.engine.escape import (
    _segment_hits_polytope,
    EscapePlanner,
    node_chain,
    pair_halfspaces,
    verify_path,
)
from cage_ros.engine.geometry import ConvexPiece, HandGeometry
from cage_ros.engine.nominal import clear_cache, evaluate_all, slice_store
from cage_ros.engine.query import check_cage, plan_query
from cage_ros.engine.result import GridSpec, Verdict
from cage_ros.engine.rotations import quat_to_matrix
from cage_ros.model.hand import Hand
from escape_oracle import check_path, paper_hand_scene
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

ID = np.array([0.0, 0.0, 0.0, 1.0])
START = np.array([0.0, 0.0, 0.015])


@pytest.fixture(scope='module')
def paper():
    return Hand.paper().geometry()


def random_rotation(rng):
    q = rng.normal(size=4)
    return quat_to_matrix(q / np.linalg.norm(q))


def mixed_hand(rng):
    """Segments, boxes, a flat triangle and a random hull: pieces of several shapes."""
    pieces = [ConvexPiece.segment(rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.02)
              for _ in range(3)]
    for _ in range(2):
        c = rng.normal(size=3) * 0.02
        pieces.append(ConvexPiece.from_points(c + rng.uniform(-0.01, 0.01, size=(8, 3))))
    pieces.append(ConvexPiece.from_points(rng.normal(size=(3, 3)) * 0.01))
    pieces.append(ConvexPiece.from_points(np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0],
                                                    [0, 0, 0.01]], float)))
    return HandGeometry(tuple(pieces))


OBJECTS = [objects.box([0.015, 0.01, 0.02]), objects.from_name('cylinder', (0.02, 0.006)),
           objects.from_name('cone', (0.02, 0.008))]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), which=st.integers(0, len(OBJECTS) - 1))
def test_pair_table_equals_pair_halfspaces(seed, which):
    rng = np.random.default_rng(seed)
    hand, obj, r = mixed_hand(rng), OBJECTS[which], random_rotation(rng)
    table = pair_table(hand, obj, r)
    k = 0
    for piece in hand.pieces:
        for part in obj.parts:
            n, h = pair_halfspaces(piece, part, r)
            tn, th = table.pair(k)
            live = np.isfinite(th)  # rows minkowski_halfspaces drops are +inf (no constraint)
            assert live.sum() == len(h)
            assert np.allclose(tn[live], n, atol=1e-12) and np.allclose(th[live], h, atol=1e-12)
            x = rng.normal(size=3) * 0.03
            assert table.max_violation(x)[k] == pytest.approx(float(np.max(n @ x - h)), abs=1e-12)
            k += 1
    assert k == len(table.starts)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), margin=st.sampled_from([0.0, 1e-4, 2e-3]))
def test_vectorised_segment_test_equals_the_per_pair_test(seed, margin):
    rng = np.random.default_rng(seed)
    hand, obj, r = mixed_hand(rng), OBJECTS[seed % len(OBJECTS)], random_rotation(rng)
    table = pair_table(hand, obj, r)
    for _ in range(20):
        xa = rng.normal(size=3) * 0.03
        xb = xa + rng.normal(size=3) * rng.choice([1e-4, 0.01, 0.05])
        if rng.random() < 0.2:
            xb = xa + np.array([0.02, 0.0, 0.0])  # axis-parallel: rows with den == 0
        per_pair = any(_segment_hits_polytope(xa, xb, *pair_halfspaces(p, q, r), margin)
                       for p in hand.pieces for q in obj.parts)
        assert table.segment_hits(xa, xb, margin) == per_pair


def test_pair_tables_are_cached_per_rotation_and_not_shared_between_hands(paper):
    cube = objects.box([0.015] * 3)
    r = quat_to_matrix(np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9]))
    assert pair_table(paper, cube, r) is pair_table(paper, cube, r.copy())
    other = Hand.paper().geometry({j: 0.0 for j in Hand.paper().joint_names})
    assert pair_table(other, cube, r) is not pair_table(paper, cube, r)


# ------------------------------------------------------------------ lazy slices


def test_lazy_slices_equal_the_full_evaluation(paper):
    cube = objects.box([0.015] * 3)
    plan = plan_query(paper, cube, START, GridSpec(voxel_size=0.002, orientations=576))
    clear_cache()
    store = slice_store(paper, cube, plan.region, plan.reduced)
    assert store.evaluated == 0
    store.ensure([3, 1, 3])
    assert store.evaluated == 2 and store.slices[0] is None
    lazy = {i: store.slices[i] for i in (1, 3)}
    graph, full = evaluate_all(paper, cube, plan.region, plan.reduced)
    assert store.evaluated == plan.reduced.n
    assert full[1] is lazy[1] and full[3] is lazy[3]  # kept, not recomputed
    clear_cache()
    _, fresh = evaluate_all(paper, cube, plan.region, plan.reduced)
    for a, b in zip(full, fresh):
        assert np.array_equal(a.free_bits, b.free_bits)
        assert np.array_equal(a.bounded_index, b.bounded_index)
        assert np.array_equal(a.bounded_label, b.bounded_label)


def test_lazy_chain_search_finds_the_same_chain(paper):
    cube = objects.box([0.015] * 3)
    plan = plan_query(paper, cube, START, GridSpec(voxel_size=0.002, orientations=576))
    red = plan.reduced
    adjacency = [[] for _ in range(red.n)]
    for i, j in np.asarray(red.edges).reshape(-1, 2):
        adjacency[int(i)].append(int(j))
        adjacency[int(j)].append(int(i))
    clear_cache()
    _, full = evaluate_all(paper, cube, plan.region, red)
    oi = int(red.nearest(ID[None])[0])
    flat = np.ravel_multi_index(plan.start_voxel, plan.region.shape)
    label = int(full[oi].label_at(np.array([flat]))[0])
    expected = node_chain(full, adjacency, oi, label)
    clear_cache()
    store = slice_store(paper, cube, plan.region, red)
    calls = []
    chain = node_chain(store, adjacency, oi, label,
                       ensure=lambda idx: (calls.append(len(idx)), store.ensure(idx)))
    assert chain == expected
    assert calls and store.evaluated <= red.n


def test_ensure_stops_between_batches_and_keeps_what_it_computed(paper):
    cube = objects.box([0.02] * 3)
    plan = plan_query(paper, cube, START, GridSpec(voxel_size=0.002, orientations=4608))
    clear_cache()
    store = slice_store(paper, cube, plan.region, plan.reduced)
    seen = []

    def check():
        seen.append(store.evaluated)
        if len(seen) > 1:
            raise TimeoutError('stop')

    with pytest.raises(TimeoutError):
        store.ensure(range(plan.reduced.n), check=check)
    assert seen == [0, store.BATCH] and store.evaluated == store.BATCH


# ------------------------------------------------------------------ straight exits


def test_straight_exit_of_an_open_hand_passes_the_oracle():
    hand = Hand.paper()
    open_hand = hand.geometry({j: 0.3 * q for j, q in hand.default_positions().items()})
    cube = objects.box([0.02] * 3)
    pl = EscapePlanner(open_hand, cube, START, ID, 0.001, 0.0, math.inf)
    path = pl.straight_exit()
    assert path is not None and len(path) == 2
    assert verify_path(open_hand, cube, path, start=(START, ID))[0]
    r = check_cage(open_hand, cube, START, ID, grid=GridSpec(voxel_size=0.001, orientations=4608))
    assert r.verdict == Verdict.ESCAPES and r.certified and r.orientations_evaluated == 0, r.detail
    assert 'straight translation' in r.detail


def test_no_straight_exit_where_the_cube_is_caged(paper):
    cube = objects.box([0.02] * 3)
    assert EscapePlanner(paper, cube, START, ID, 0.001, 0.0, math.inf).straight_exit() is None


@pytest.mark.parametrize('angles', [(25.0, 20.0, 20.0, 20.0), (40.0, 30.0, 30.0, 30.0)])
def test_straight_exits_pass_the_independent_oracle(angles):
    joints = {
        f'finger{f}_joint{j + 1}': math.radians(angles[j]) for f in range(8) for j in range(4)
    }
    hand = Hand.paper().geometry(joints)
    cube = objects.box([0.012] * 3)
    path = EscapePlanner(hand, cube, START, ID, 0.001, 0.0, math.inf).straight_exit()
    assert path is not None
    scene = paper_hand_scene(angles, half=np.asarray(cube.dimensions) / 2)
    ok, why = check_path(scene, path, start=(START, ID), spacing=2e-5)
    assert ok, why


# ------------------------------------------------------------------ laziness on the paper's case


@pytest.mark.parametrize('n', [576, 4608])
def test_certified_escape_of_the_15mm_cube_evaluates_part_of_the_grid(paper, n, monkeypatch):
    """
    The lazy chain search.

    (the sampling-based search, which usually finds this escape first, is given no time here).
    """
    from cage_ros.engine import certify

    monkeypatch.setattr(certify, 'SAMPLING_PROBE_SHARE', 0.0)
    monkeypatch.setattr(certify, 'SAMPLING_FIRST_SHARE', 0.0)
    monkeypatch.setattr(certify, 'SAMPLING_LEVEL_SHARE', 0.0)
    clear_cache()
    cube = objects.box([0.015] * 3)
    r = check_cage(paper, cube, START, ID, grid=GridSpec(voxel_size=0.001, orientations=n))
    assert r.verdict == Verdict.ESCAPES and r.certified, r.detail
    red = orientations.reduce(orientations.grid(n), cube.symmetry)
    assert 0 < r.orientations_evaluated < red.n, r.detail
    assert f'of {red.n} orientations evaluated' in r.detail
    assert r.free_components >= 1
    assert verify_path(paper, cube, r.escape_path, start=(START, ID))[0]


def test_two_threads_on_one_store_do_not_wait_for_each_other(paper):
    """
    A query is not held up while another thread completes the same store.

    A query that needs one orientation is not held up while another thread completes
    the same store (the monitor and a service call share stores).
    """
    import threading

    cube = objects.box([0.02] * 3)
    plan = plan_query(paper, cube, START, GridSpec(voxel_size=0.001, orientations=4608))
    clear_cache()
    store = slice_store(paper, cube, plan.region, plan.reduced)
    started = threading.Event()
    full = threading.Thread(target=store.complete, kwargs={'progress': lambda d, n: started.set()})
    full.start()
    try:
        assert started.wait(30), 'the full evaluation did not start'
        last = plan.reduced.n - 1
        store.ensure([last])
        assert store.slices[last] is not None
        assert full.is_alive(), 'the single orientation waited for the whole evaluation'
    finally:
        full.join(120)
    assert store.evaluated == plan.reduced.n
