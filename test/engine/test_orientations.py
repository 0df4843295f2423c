"""
Tests of cage_ros.engine.orientations: Hopf grids, neighbour graphs, covering radii, symmetry.

Fast (≈ 20 s on 2 cores).  The full recomputation of the 36864-sample hulls (≈ 20 s more)
runs only with CAGE_ROS_SLOW_TESTS=1; the default run checks the shipped 36864 data.
"""

from __future__ import annotations

import os

from cage_ros.engine import orientations as o
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

SOUNDNESS_DEG = {72: 56.3, 576: 27.9, 4608: 13.9, 36864: 6.95}
FAST_SIZES = (72, 576, 4608)
slow = pytest.mark.skipif(not os.environ.get('CAGE_ROS_SLOW_TESTS'),
                          reason='set CAGE_ROS_SLOW_TESTS=1 for the 36864 recomputation')


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    """Keep the user cache of the tests out of the real home directory."""
    monkeypatch.setenv('CAGE_ROS_CACHE_DIR', str(tmp_path_factory.getbasetemp() / 'cache'))


def _nearest_angle(quats: np.ndarray, tree: cKDTree, q: np.ndarray) -> np.ndarray:
    """Rotation angle from each of ``q`` to the nearest of ``quats`` (tree on ``±quats``)."""
    chord, _ = tree.query(q)
    return 4.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0))


def _sampled_covering(quats: np.ndarray, m: int = 20000, seed: int = 0) -> float:
    """Max over m random orientations of the rotation angle to the nearest of ``quats``."""
    tree = cKDTree(np.concatenate([quats, -quats]))
    return float(_nearest_angle(quats, tree, o.random_quaternions(m, seed)).max())


def _climbed_covering(quats: np.ndarray, m: int = 20000, top: int = 200, iters: int = 150,
                      seed: int = 0) -> float:
    """
    Return a lower estimate of the covering radius that does not use the hull.

    From the ``top`` worst of m random orientations, a (1+1) evolution strategy climbs the distance
    to the nearest sample up to a local maximum (a Voronoi vertex).
    """
    rng = np.random.default_rng(seed)
    tree = cKDTree(np.concatenate([quats, -quats]))
    x = o.random_quaternions(m, seed)
    fx = _nearest_angle(quats, tree, x)
    keep = np.argsort(fx)[-top:]
    x, fx = x[keep], fx[keep]
    step = np.full(top, 0.3 * float(fx.max()))
    for _ in range(iters):
        cand = x + step[:, None] * rng.normal(size=x.shape) / 4.0
        cand /= np.linalg.norm(cand, axis=1, keepdims=True)
        fc = _nearest_angle(quats, tree, cand)
        better = fc > fx
        x[better], fx[better] = cand[better], fc[better]
        step = np.where(better, step * 1.3, step * 0.85)
    return float(fx.max())


def _is_connected(n: int, edges: np.ndarray) -> bool:
    if n == 1:
        return True
    adj = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)[0] == 1


def _assert_clean_edges(n: int, edges: np.ndarray) -> None:
    assert edges.ndim == 2 and edges.shape[1] == 2
    assert np.issubdtype(edges.dtype, np.integer)
    assert np.all(edges[:, 0] < edges[:, 1])  # i < j, no self-loops
    assert np.all((edges >= 0) & (edges < n))
    assert len(np.unique(edges, axis=0)) == len(edges)


# ------------------------------------------------------------------------- quaternion maths

def test_quaternion_helpers_agree_with_matrices():
    a, b = o.random_quaternions(50, 1), o.random_quaternions(50, 2)
    ra, rb = o.quat_to_matrix(a), o.quat_to_matrix(b)
    assert np.allclose(o.quat_to_matrix(o.quat_multiply(a, b)), ra @ rb, atol=1e-12)
    assert np.allclose(np.linalg.det(ra), 1.0)
    assert np.allclose(o.matrix_to_quat(ra), a, atol=1e-12)  # a is canonically signed
    assert np.allclose(o.rotate_z_axis(a), ra[:, :, 2], atol=1e-12)
    # known rotation: +90° about z takes x to y
    qz = o.axis_angle_quat([0, 0, 1], np.pi / 2)
    assert np.allclose(o.quat_to_matrix(qz) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_rotation_angle():
    axis = np.array([1.0, 2.0, -0.5])
    for ang in (0.0, 1e-7, 0.3, 2.0, np.pi):
        q = o.axis_angle_quat(axis, ang)
        assert o.rotation_angle(o._identity_quat(), q) == pytest.approx(ang, abs=1e-12)
        assert o.rotation_angle(q, -q) == pytest.approx(0.0, abs=1e-12)
    a, b = o.random_quaternions(100, 3), o.random_quaternions(100, 4)
    rel = o.quat_multiply(o.quat_conjugate(a), b)
    expected = 2 * np.arccos(np.clip(np.abs(rel[:, 3]), 0, 1))
    assert np.allclose(o.rotation_angle(a, b), expected, atol=1e-9)
    assert np.allclose(o.rotation_angle(a, -b), expected, atol=1e-9)


def test_canonical_sign_rule():
    q = np.array([[0.1, 0.2, 0.3, -0.9], [-0.6, 0.8, 0, 0.0], [0, -1.0, 0, 0]])
    c = o.canonical_sign(q)
    assert c[0, 3] > 0 and c[1, 0] > 0 and c[2, 1] > 0
    assert np.allclose(np.abs(c), np.abs(q))


# ------------------------------------------------------------------------------ Hopf grid

def test_healpix_centres():
    for nside in (1, 2, 4, 8):
        d = o.healpix_centres(nside)
        assert d.shape == (12 * nside * nside, 3)
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
        # antipodally symmetric and no repeats
        dist, _ = cKDTree(d).query(-d)
        assert dist.max() < 1e-12
        assert cKDTree(d).query(d, k=2)[0][:, 1].min() > 0.1 / nside
        # equal-area: 12 nside² pixels ⇒ mean z = 0 and each z-band has its share
        assert abs(d[:, 2].mean()) < 1e-12
    d1 = o.healpix_centres(1)
    assert np.allclose(np.sort(np.unique(np.round(d1[:, 2], 12))), [-2 / 3, 0, 2 / 3])


@pytest.mark.parametrize('n', o.VALID_SIZES)
def test_hopf_grid_structure(n):
    h = o.hopf_grid(n)
    k = o.VALID_SIZES.index(n)
    q = h.quaternions
    assert q.shape == (n, 4) and q.dtype == np.float64
    assert len(h.base_points) == 12 * 4 ** k and len(h.fibre_angles) == 6 * 2 ** k
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert np.all(q[:, 3] > 0)  # canonical sign (no sample has w = 0)
    assert np.array_equal(o.canonical_sign(q), q)
    # the structure the engine relies on: R(q) z = base point; fibre = spin about own z
    assert np.allclose(o.rotate_z_axis(q), h.base_points[h.base_index], atol=1e-13)
    qb = o.shortest_arc_quat(h.base_points[h.base_index])
    spin = o.quat_multiply(o.quat_conjugate(qb), q)
    assert np.allclose(spin[:, :2], 0, atol=1e-13)
    assert np.allclose(o.rotation_angle(qb, q),
                       np.minimum(h.fibre_angles, 2 * np.pi - h.fibre_angles)[h.fibre_index])
    # every (base, fibre) pair once; no two samples equal up to sign
    assert len(np.unique(h.base_index * len(h.fibre_angles) + h.fibre_index)) == n
    nearest_other = cKDTree(np.concatenate([q, -q])).query(q, k=2)[0][:, 1]
    assert nearest_other.min() > 0.01


def test_invalid_size_names_valid_sizes():
    for bad in (0, 71, 100, 4609, 72 * 8 ** 4):
        with pytest.raises(ValueError, match='72, 576, 4608, 36864'):
            o.hopf_grid(bad)


@pytest.mark.parametrize('n', (72, 576))
def test_grid_is_isometric_to_the_paper_formula(n):
    """
    Yershova et al.'s own map gives the same pairwise distances.

    Yershova et al.'s own map (w, x, y, z) = (cos θ/2 cos ψ/2, cos θ/2 sin ψ/2,
    sin θ/2 cos(φ + ψ/2), sin θ/2 sin(φ + ψ/2)) gives the same pairwise distances.
    """
    h = o.hopf_grid(n)
    d = h.base_points[h.base_index]
    th, ph = np.arccos(np.clip(d[:, 2], -1, 1)), np.arctan2(d[:, 1], d[:, 0])
    ps = h.fibre_angles[h.fibre_index]
    paper = np.stack([np.cos(th / 2) * np.sin(ps / 2), np.sin(th / 2) * np.cos(ph + ps / 2),
                      np.sin(th / 2) * np.sin(ph + ps / 2), np.cos(th / 2) * np.cos(ps / 2)], 1)
    ours = h.quaternions
    assert np.allclose(np.sort(np.abs(ours @ ours.T).ravel()),
                       np.sort(np.abs(paper @ paper.T).ravel()), atol=1e-12)


# -------------------------------------------------------------- covering radius and graph

@pytest.mark.parametrize('n', FAST_SIZES)
def test_covering_radius_is_rigorous_and_tight(n):
    g = o.grid(n)
    sampled = _sampled_covering(g.quaternions)
    assert sampled <= g.covering_radius
    # uniform sampling finds the deepest holes slowly (4608: 0.89 of the bound) ...
    assert sampled >= 0.85 * g.covering_radius
    # ... an independent local search finds them: the bound is tight
    climbed = _climbed_covering(g.quaternions)
    assert climbed <= g.covering_radius
    assert climbed >= 0.99 * g.covering_radius
    assert np.degrees(g.covering_radius) == pytest.approx(SOUNDNESS_DEG[n], rel=0.005)


def test_covering_radius_36864_shipped():
    g = o.grid(36864)
    assert np.degrees(g.covering_radius) == pytest.approx(SOUNDNESS_DEG[36864], rel=0.005)
    assert _sampled_covering(g.quaternions) <= g.covering_radius
    assert _climbed_covering(g.quaternions) >= 0.99 * g.covering_radius
    _assert_clean_edges(g.n, g.edges)
    assert g.degrees.min() >= 6 and _is_connected(g.n, g.edges)


@pytest.mark.parametrize('n', FAST_SIZES)
def test_neighbour_graph(n):
    g = o.grid(n)
    _assert_clean_edges(n, g.edges)
    assert _is_connected(n, g.edges)
    deg = g.degrees
    assert deg.min() >= 6
    assert 12 <= deg.mean() <= 18, deg.mean()  # 3-D Delaunay graphs: ≈ 14-16
    # neighbours() is symmetric and agrees with edges
    for i in range(0, n, max(1, n // 50)):
        for j in g.neighbours(i):
            assert i in g.neighbours(j)
    assert deg.sum() == 2 * len(g.edges)
    # the nearest other sample is always a Delaunay neighbour
    q = g.quaternions
    _, idx = cKDTree(np.concatenate([q, -q])).query(q, k=2)
    nn = idx[:, 1] % n
    pairs = {tuple(e) for e in g.edges}
    assert all((min(i, j), max(i, j)) in pairs for i, j in enumerate(nn))


def test_graph_is_the_voronoi_touching_graph():
    """
    Edges = pairs of samples that share a Voronoi vertex.

    For every edge there is a facet centre equidistant (to 1e-9) from both, and all sites there are
    linked.
    """
    g = o.grid(576)
    from scipy.spatial import ConvexHull

    pts = np.concatenate([g.quaternions, -g.quaternions])
    hull = ConvexHull(pts)
    c = hull.equations[:, :4]
    facet_cos = np.einsum('fd,fkd->fk', c, pts[hull.simplices]).min(axis=1)
    dots = np.abs(c @ g.quaternions.T)  # (F, n)
    on_sphere = dots >= facet_cos[:, None] - 1e-9
    touching = set()
    for row in on_sphere:
        ids = np.flatnonzero(row)
        touching.update((a, b) for a in ids for b in ids if a < b)
    assert touching == {tuple(e) for e in g.edges}


def test_nearest():
    g = o.grid(4608)
    assert np.array_equal(g.nearest(g.quaternions), np.arange(g.n))
    assert np.array_equal(g.nearest(-g.quaternions), np.arange(g.n))
    assert g.nearest(g.quaternions[17]) == 17
    q = o.random_quaternions(3000, 5)
    brute = np.argmax(np.abs(q @ g.quaternions.T), axis=1)
    assert np.array_equal(g.nearest(q), brute)
    assert np.array_equal(g.nearest(3.0 * q), brute)  # input need not be normalised
    assert np.all(o.rotation_angle(q, g.quaternions[g.nearest(q)]) <= g.covering_radius)


def test_grid_cached_and_matrices():
    g = o.grid(576)
    assert o.grid(576) is g
    r = g.rotation_matrices
    assert r.shape == (576, 3, 3)
    assert np.allclose(r @ np.transpose(r, (0, 2, 1)), np.eye(3), atol=1e-12)
    assert np.allclose(r[:, :, 2], g.base_points[g.base_index])


def test_random_sample_is_much_worse():
    """
    A random sample of 576 orientations covers SO(3) much worse than the Hopf grid.

    (SOUNDNESS.md: ≈ 41° against 27.9°).
    """
    hopf = o.grid(576).covering_radius
    for seed in range(3):
        q = o.random_quaternions(576, seed)
        rnd = 2 * o.sphere_hull_graph(np.concatenate([q, -q])).covering_angle
        assert rnd > 1.3 * hopf, (np.degrees(rnd), np.degrees(hopf))


# ----------------------------------------------------------------------------- disk cache

def test_disk_cache_roundtrip_and_stale_entry(tmp_path, monkeypatch):
    monkeypatch.setenv('CAGE_ROS_CACHE_DIR', str(tmp_path))
    monkeypatch.setattr(o, 'DISK_CACHE_MIN_POINTS', 100)
    q = o.hopf_grid(576).quaternions
    labels = np.concatenate([np.arange(576), np.arange(576)])
    first = o._cached_sphere_hull('test_grid', q, labels)
    files = list(tmp_path.glob('test_grid-*.npz'))
    assert len(files) == 1
    second = o._cached_sphere_hull('test_grid', q, labels)
    assert np.array_equal(first.edges, second.edges)
    assert first.covering_angle == second.covering_angle
    # a stale file (other points under the same name) is ignored, never trusted
    bogus = o.SphereHull(np.zeros((1, 2), dtype=np.int64), 0.0)
    o.save_hull_entry(files[0], q[::-1].copy(), bogus, labels)
    third = o._cached_sphere_hull('test_grid', q, labels)
    assert np.array_equal(third.edges, first.edges)
    # so is an entry for the same points with other labels
    o.save_hull_entry(files[0], q, bogus, labels[::-1].copy())
    fourth = o._cached_sphere_hull('test_grid', q, labels)
    assert np.array_equal(fourth.edges, first.edges)


@slow
def test_shipped_36864_data_matches_recomputation():
    g = o.OrientationGrid(*o.hopf_grid(36864))
    labels = np.concatenate([np.arange(g.n), np.arange(g.n)])
    fresh = o.sphere_hull_graph(np.concatenate([g.quaternions, -g.quaternions]), labels)
    shipped = o.grid(36864)
    assert np.array_equal(fresh.edges, shipped.edges)
    assert 2 * fresh.covering_angle == pytest.approx(shipped.covering_radius, abs=1e-12)
    group = o.cube_group()
    _, members, rep = o.finite_class_members(g.quaternions, group)
    fresh = o.sphere_hull_graph(np.concatenate([members, -members]), np.concatenate([rep, rep]))
    red = o.reduce(shipped, group)
    assert np.array_equal(fresh.edges, red.edges)
    assert 2 * fresh.covering_angle == pytest.approx(red.covering_radius, abs=1e-12)


# ------------------------------------------------------------------------- symmetry groups

def _box_vertices(dims):
    signs = np.array(np.meshgrid(*[[-1, 1]] * 3, indexing='ij')).reshape(3, -1).T
    return 0.5 * signs * np.asarray(dims, dtype=float)


@pytest.mark.parametrize('dims,size', [((1, 1, 1), 24), ((0.02, 0.02, 0.05), 8),
                                       ((2, 1, 2), 8), ((1, 2, 3), 4),
                                       ((1, 1 + 1e-12, 1), 24), ((1, 1 + 1e-6, 1), 8)])
def test_box_group(dims, size):
    g = o.box_group(dims)
    assert g.shape == (size, 4)
    assert np.allclose(g[0], [0, 0, 0, 1])
    o._check_group(g)  # closed, identity, no repeats
    verts = _box_vertices(dims)
    tree = cKDTree(verts)
    for r in o.quat_to_matrix(g):
        assert tree.query(verts @ r.T)[0].max() < 1e-6 * max(dims)  # maps the box onto itself


def test_group_validation():
    assert np.allclose(o.identity_group(), [[0, 0, 0, 1]])
    assert len(o.cube_group()) == 24
    with pytest.raises(ValueError):
        o.reduce(o.grid(72), o.cube_group()[1:])  # no identity
    with pytest.raises(ValueError):
        o.reduce(o.grid(72), o.box_group((1, 2, 3))[:3])  # not closed
    with pytest.raises(ValueError):
        o.reduce(o.grid(72), 'helical')


def test_canonicalise_is_a_class_function():
    group = o.cube_group()
    q = o.random_quaternions(500, 6)
    canon, idx = o.canonicalise(q, group)
    assert np.allclose(canon, o.canonical_sign(o.quat_multiply(q, group[idx])))
    for s in group:
        other, _ = o.canonicalise(o.quat_multiply(q, s), group)
        assert np.allclose(other, canon, atol=1e-12)
    # the canonical one is closest to the identity
    all_w = np.abs(o.quat_multiply(q[:, None, :], group[None, :, :])[..., 3])
    assert np.allclose(np.abs(canon[:, 3]), all_w.max(axis=1))


# ----------------------------------------------------------------------- finite reduction

@pytest.mark.parametrize('n', (576, 4608))
def test_cube_reduction(n):
    g = o.grid(n)
    group = o.cube_group()
    r = o.reduce(g, group)
    assert o.reduce(g, group) is r  # cached
    assert abs(r.n * 24 - n) <= 0.2 * n  # ≈ N/24 representatives
    assert r.samples_represented == 24 * r.n == len(r.members)
    # representatives are grid samples and canonical
    assert np.array_equal(g.nearest(r.quaternions),
                          np.flatnonzero(o.canonicalise(g.quaternions, group)[1] == 0))
    canon, idx = o.canonicalise(r.quaternions, group)
    assert np.all(idx == 0) and np.allclose(canon, r.quaternions)
    # the invariance the engine relies on: nearest(q·s) == nearest(q)
    q = o.random_quaternions(2000, 7)
    base = r.nearest(q)
    for s in group:
        assert np.array_equal(r.nearest(o.quat_multiply(q, s)), base)
    assert np.array_equal(r.nearest(r.quaternions), np.arange(r.n))
    # covering radius of P: rigorous, tight, a little worse than the full grid
    sampled = _sampled_covering(r.members)
    assert sampled <= r.covering_radius
    assert sampled >= 0.85 * r.covering_radius
    assert _climbed_covering(r.members) >= 0.99 * r.covering_radius
    assert g.covering_radius <= r.covering_radius * 1.001 <= 1.15 * g.covering_radius
    # the class found by nearest() has a member within the covering radius
    members = np.stack([r.class_members(i) for i in base[:200]])  # (200, 24, 4)
    ang = o.rotation_angle(q[:200, None, :], members).min(axis=1)
    assert ang.max() <= r.covering_radius
    # graph
    _assert_clean_edges(r.n, r.edges)
    assert _is_connected(r.n, r.edges)
    assert r.degrees.min() >= 6


def test_identity_reduction_is_the_grid():
    g = o.grid(576)
    r = o.reduce(g, o.identity_group())
    assert np.array_equal(r.quaternions, g.quaternions)
    assert np.array_equal(r.edges, g.edges)
    assert r.covering_radius == g.covering_radius and r.samples_represented == 576


def test_box_reduction_sizes():
    g = o.grid(4608)
    for dims, order in (((1, 2, 3), 4), ((1, 1, 2), 8)):
        r = o.reduce(g, o.box_group(dims))
        assert abs(r.n * order - g.n) <= 0.15 * g.n
        assert _is_connected(r.n, r.edges)
        q = o.random_quaternions(500, 8)
        for s in o.box_group(dims):
            assert np.array_equal(r.nearest(o.quat_multiply(q, s)), r.nearest(q))


# ------------------------------------------------------------------------ axial reduction

def _random_spin(q, seed):
    psi = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(q))
    return o.quat_multiply(q, o.axis_angle_quat(np.array([0.0, 0.0, 1.0]), psi))


@pytest.mark.parametrize('n', (72, 576, 4608))
def test_axial_reduction(n):
    g = o.grid(n)
    r = o.reduce(g, 'axial')
    assert r.n == len(g.base_points) and r.samples_represented == n
    assert np.allclose(o.rotate_z_axis(r.quaternions), g.base_points, atol=1e-13)
    q = o.random_quaternions(3000, 9)
    near = r.nearest(q)
    assert np.array_equal(r.nearest(_random_spin(q, 10)), near)  # depends only on R(q)·z
    dirs = o.rotate_z_axis(q)
    assert np.array_equal(near, np.argmax(dirs @ g.base_points.T, axis=1))
    # covering radius: base-point dispersion on S², rigorous and tight
    sampled = np.arccos(np.clip((dirs @ g.base_points.T).max(axis=1), -1, 1)).max()
    assert sampled <= r.covering_radius and sampled >= 0.85 * r.covering_radius
    _assert_clean_edges(r.n, r.edges)
    assert _is_connected(r.n, r.edges) and r.degrees.min() >= 3
    assert len(r.class_members(0)) == len(g.fibre_angles)


@pytest.mark.parametrize('n', (72, 576, 4608))
def test_axial_flip_reduction(n):
    g = o.grid(n)
    r = o.reduce(g, 'axial_flip')
    assert 2 * r.n == len(g.base_points) and r.samples_represented == n
    z = o.rotate_z_axis(r.quaternions)
    lead = z[:, [2, 1, 0]][np.arange(r.n), np.argmax(np.abs(z[:, [2, 1, 0]]) > 1e-9, axis=1)]
    assert np.all(lead > 0)  # z > 0, on the equator y > 0, then x > 0
    gram = np.abs(z @ z.T) - 2 * np.eye(r.n)
    assert gram.max() < 1 - 1e-9  # no two representative axes equal or antipodal
    q = o.random_quaternions(3000, 11)
    near = r.nearest(q)
    flip = o.quat_multiply(q, o.axis_angle_quat(np.array([1.0, 0.0, 0.0]), np.pi))
    assert np.array_equal(r.nearest(flip), near)
    assert np.array_equal(r.nearest(_random_spin(flip, 12)), near)
    dirs = o.rotate_z_axis(q)
    assert np.array_equal(near, np.argmax(np.abs(dirs @ z.T), axis=1))
    _assert_clean_edges(r.n, r.edges)
    assert _is_connected(r.n, r.edges)
    assert len(r.class_members(0)) == 2 * len(g.fibre_angles)


def test_full_reduction():
    r = o.reduce(o.grid(576), 'full')
    assert r.n == 1 and len(r.edges) == 0 and r.covering_radius == 0.0
    assert r.samples_represented == 576
    assert np.all(r.nearest(o.random_quaternions(10, 13)) == 0)
