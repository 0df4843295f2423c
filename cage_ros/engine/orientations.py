"""
Uniform orientation grids on SO(3), their Delaunay neighbour graphs and symmetry reduction.

Conventions
-----------
* Quaternions are unit quaternions in ROS order ``(x, y, z, w)``, float64, Hamilton
  product.  ``q`` and ``-q`` are the same rotation; stored samples carry a canonical sign
  (see :func:`canonical_sign`).
* All angles are radians.  "Rotation angle" between two orientations is the angle of the
  relative rotation ``q1⁻¹·q2`` (in ``[0, π]``); it is twice the angle between the unit
  quaternions on S³ (taking the nearer of ``±q``).
* The object at orientation ``R`` occupies ``R @ O``.  An object symmetry ``S`` (a rotation
  with ``S @ O = O``) acts on the right: ``R`` and ``R·S`` give the same occupancy.

Contents
--------
* :func:`healpix_centres` – HEALPix ring-scheme pixel centres on S² (no healpy needed).
* :func:`hopf_grid` – the Hopf-fibration grid of Yershova, Jain, LaValle & Mitchell (IJRR
  2010) with ``72·8^k`` samples.  Every sample is ``q = q_min(d) · q_z(ψ)``: ``d`` is a
  HEALPix base point, ``q_min(d)`` the shortest rotation taking the object z axis to ``d``
  and ``ψ`` the spin about the object's own z axis.  Hence ``R(q) @ [0, 0, 1] == d``.
  (The paper writes the fibre on the other side and uses x as the pole; inverting every
  sample and relabelling x→z is an isometry of SO(3), so the two grids have the same
  geometry: covering radius, neighbour graph.)
* :class:`OrientationGrid` / :func:`grid` – the grid with its neighbour graph (Delaunay on
  S³ with ``q ≡ -q``, i.e. the edges of the 4-D convex hull of ``{±q}``) and a rigorous
  covering radius computed from that hull.
* :func:`reduce` / :class:`ReducedGrid` – symmetry reduction for a finite rotation group
  (:func:`cube_group`, :func:`box_group`, :func:`identity_group`), a continuous axial
  symmetry (``'axial'``, ``'axial_flip'``) or a sphere (``'full'``).

Caching
-------
:func:`grid` and :func:`reduce` are cached in-process.  The convex hulls behind the
neighbour graph and the covering radius take ≈ 0.1 s (576), ≈ 1 s (4608) and ≈ 7.5 s
(36864; its cube reduction ≈ 8-10 s) on one core, and any of them costs a fresh process the
import of scipy.spatial, so every hull is also cached on disk (:func:`_cached_sphere_hull`):
first in the precomputed files shipped in ``cage_ros/data/grids/`` (written by
``scripts/make_grids.py``: the 72, 576 and 4608 grids with their box-group reductions,
≈ 380 kB, and the 36864 grid with its cube reduction, < 1 MB each; the package build
installs them as package data), then in the user cache directory ``$CAGE_ROS_CACHE_DIR``,
else ``$XDG_CACHE_HOME/cage_ros``, else ``~/.cache/cage_ros`` (atomic writes).  A cached
entry is used only if the point set and labels it was computed for match the current ones
(both are stored with the entry and compared) and its edges are well formed, so a stale,
foreign or damaged file can cost time but never give a wrong answer.  Failing to write the
cache is not an error.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import hashlib
import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .cache import Cache, identity

# the quaternion helpers the grids are built with (defined in rotations; importable from here too)
from .rotations import (  # noqa: F401
    axis_angle_quat,
    canonical_sign,
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
    random_quaternions,
    rotate_z_axis,
    rotation_angle,
    TIE_TOL,
)

__all__ = [
    'VALID_SIZES', 'healpix_centres', 'hopf_grid', 'HopfGrid', 'OrientationGrid', 'grid',
    'ReducedGrid', 'reduce', 'cube_group', 'box_group', 'identity_group',
    'canonicalise', 'sphere_hull_graph', 'SphereHull', 'shortest_arc_quat',
    'finite_class_members', 'reduced_cache_name', 'save_hull_entry', 'hull_cache_digest',
]

#: The sizes :func:`hopf_grid` accepts: 72·8^k for resolution levels k = 0..3.
VALID_SIZES = (72, 576, 4608, 36864)

#: Convex hulls of at least this many points are cached on disk: all of them, since even a
#: small one costs the import of scipy.spatial (0.3-1 s) in a fresh process.
DISK_CACHE_MIN_POINTS = 0

_DATA_DIR = Path(__file__).resolve().parents[1] / 'data' / 'grids'


# ---------------------------------------------------------------------------------------
# Quaternion helpers (x, y, z, w): cage_ros.engine.rotations
# ---------------------------------------------------------------------------------------

def _identity_quat() -> np.ndarray:
    return np.array([0.0, 0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------
# The Hopf-fibration grid
# ---------------------------------------------------------------------------------------

def healpix_centres(nside: int) -> np.ndarray:
    """
    Return unit vectors ``(12·nside², 3)`` of the HEALPix pixel centres, ring scheme order.

    Górski et al. (2005): rings ``i = 1 .. 4·nside − 1`` from the north pole.  Polar caps
    (``i < nside``): ``4i`` pixels at ``z = 1 − i²/(3 nside²)``, ``φ = π/(2i)·(j − ½)``;
    the equatorial belt (``nside ≤ i ≤ 3 nside``): ``4 nside`` pixels at
    ``z = 4/3 − 2i/(3 nside)``, ``φ = π/(2 nside)·(j − s/2)`` with
    ``s = (i − nside + 1) mod 2``; the south cap mirrors the north.  ``j = 1 .. pixels``.
    The set is symmetric under ``d → −d``.
    """
    if nside < 1:
        raise ValueError('nside must be >= 1')
    z_list, phi_list = [], []
    for i in range(1, 4 * nside):
        if i < nside or i > 3 * nside:
            ic = i if i < nside else 4 * nside - i
            j = np.arange(1, 4 * ic + 1)
            z = 1.0 - ic * ic / (3.0 * nside * nside)
            z = z if i < nside else -z
            phi = np.pi / (2.0 * ic) * (j - 0.5)
        else:
            j = np.arange(1, 4 * nside + 1)
            z = 4.0 / 3.0 - 2.0 * i / (3.0 * nside)
            s = (i - nside + 1) % 2
            phi = np.pi / (2.0 * nside) * (j - 0.5 * s)
        z_list.append(np.full(len(j), z))
        phi_list.append(phi)
    z = np.concatenate(z_list)
    phi = np.concatenate(phi_list)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def shortest_arc_quat(d: np.ndarray) -> np.ndarray:
    """
    ``q_min(d)`` ``(..., 4)``: the shortest rotation taking ``[0, 0, 1]`` to unit ``d``.

    Its axis ``z × d`` lies in the xy plane.  Undefined for ``d = −z``.
    """
    d = np.asarray(d, dtype=float)
    q = np.stack([-d[..., 1], d[..., 0], np.zeros(d.shape[:-1]), 1.0 + d[..., 2]], axis=-1)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError('shortest_arc_quat is undefined for d = -z')
    return q / norm


class HopfGrid(NamedTuple):
    """
    Raw samples of :func:`hopf_grid`.

    quaternions : (N, 4) unit quaternions (x, y, z, w), canonical sign.
    base_index : (N,) index into ``base_points`` (``R(q) @ z == base_points[base_index]``).
    fibre_index : (N,) index into ``fibre_angles`` (spin about the object z axis).
    base_points : (B, 3) HEALPix centres, ``B = 12·4^k``.
    fibre_angles : (F,) spins ψ (rad), ``F = 6·2^k``, ``ψ_j = (j + ½)·2π/F``.
    """

    quaternions: np.ndarray
    base_index: np.ndarray
    fibre_index: np.ndarray
    base_points: np.ndarray
    fibre_angles: np.ndarray


def _level(n: int) -> int:
    if n not in VALID_SIZES:
        raise ValueError(f'Hopf grid size must be one of {VALID_SIZES} (72·8^k), got {n}')
    return VALID_SIZES.index(n)


def hopf_grid(n: int) -> HopfGrid:
    """
    Return the Hopf-fibration grid with ``n = 72·8^k`` samples (k = 0..3, see :data:`VALID_SIZES`).

    Base: HEALPix with ``nside = 2^k`` (``12·4^k`` points ``d`` on S²).  Fibre: ``6·2^k``
    spins ``ψ_j = (j + ½)·2π/(6·2^k)`` about the object z axis.  Sample
    ``q = q_min(d)·q_z(ψ)`` (see module docstring), so ``R(q) @ z == d``.  Samples are
    ordered base-major: index ``= base_index·F + fibre_index``.
    """
    k = _level(n)
    base = healpix_centres(2 ** k)
    nf = 6 * 2 ** k
    psi = (np.arange(nf) + 0.5) * (2.0 * np.pi / nf)
    qb = shortest_arc_quat(base)
    qz = axis_angle_quat(np.array([0.0, 0.0, 1.0]), psi)
    q = quat_multiply(qb[:, None, :], qz[None, :, :]).reshape(-1, 4)
    q = canonical_sign(q / np.linalg.norm(q, axis=1, keepdims=True))
    bi, fi = np.divmod(np.arange(len(q)), nf)
    return HopfGrid(q, bi, fi, base, psi)


# ---------------------------------------------------------------------------------------
# Convex hull on the sphere: Delaunay edges and a rigorous covering radius
# ---------------------------------------------------------------------------------------

class SphereHull(NamedTuple):
    """
    Result of :func:`sphere_hull_graph`.

    edges : (E, 2) int, pairs ``i < j`` of *labels* adjacent in the spherical Delaunay
        triangulation (hull edges), unique, no self-loops.
    covering_angle : rigorous upper bound (rad) of the largest angle on the sphere from any
        point to the nearest input point (the *spherical* angle, not a rotation angle).
    """

    edges: np.ndarray
    covering_angle: float


def sphere_hull_graph(points: np.ndarray, labels: np.ndarray | None = None,
                      margin: float = 1e-9, cospherical_tol: float = 1e-9) -> SphereHull:
    """
    Delaunay graph and covering angle of unit vectors ``points`` (P, D) on S^(D−1).

    The convex hull of points on a sphere is their spherical Delaunay triangulation; each
    facet's unit outward normal ``c`` is the circumcentre of its cell (a Voronoi vertex).

    *Covering angle.*  The radial projections of the hull facets cover the sphere, and every
    point of a facet's spherical cell is within the cell's circumradius of one of the
    cell's vertices (nearest vertex by angle = nearest in the facet plane, which is within
    the planar circumradius).  So the maximum over facets of the angle between ``c`` and
    the facet's vertices bounds the distance from any point of the sphere to the set; it is
    attained at that Voronoi vertex, so the bound is tight.  We take the maximum over *all*
    vertices of each facet (absorbing round-off in ``c``) and add ``margin`` (rad).

    *Edges.*  Hull edges, plus every pair of points that lie on a common circumsphere
    within ``cospherical_tol`` (chord length): points whose Voronoi cells share a vertex.
    The Hopf grids are degenerate (up to 8 co-spherical points per Voronoi vertex); qhull
    triangulates such facets arbitrarily, and the extra pairs make the graph independent
    of that choice.  The graph is thus the Voronoi "touching" graph: a superset of the
    face-adjacency graph (safe for connectivity over-approximation).

    ``labels`` (P,) maps each point to a node (e.g. ``q`` and ``−q`` to one sample); edges
    are between labels, ``i < j``, unique, self-loops dropped.  Raises if a point is not a
    hull vertex (a duplicate) or a cap reaches a hemisphere.
    """
    from scipy.spatial import ConvexHull

    pts = np.asarray(points, dtype=float)
    labels = np.arange(len(pts)) if labels is None else np.asarray(labels)
    hull = ConvexHull(pts)
    if len(hull.vertices) != len(pts):
        raise ValueError(f'{len(pts) - len(hull.vertices)} points are not hull vertices '
                         '(duplicates or not on the sphere)')
    simp = hull.simplices
    normals = hull.equations[:, :-1]
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    facet_cos = np.einsum('fd,fkd->fk', normals, pts[simp]).min(axis=1)
    if float(facet_cos.min()) <= 0.0:
        raise ValueError('a Delaunay cap reaches a hemisphere: the point set is too sparse')
    covering = float(np.arccos(min(1.0, float(facet_cos.min())))) + margin
    pairs = np.concatenate([_simplex_pairs(simp),
                            _cospherical_pairs(pts, normals, facet_cos, cospherical_tol)])
    return SphereHull(_label_edges(pairs, labels), covering)


def _simplex_pairs(simplices: np.ndarray) -> np.ndarray:
    """(F·C(D,2), 2) all vertex pairs of the simplices (F, D)."""
    a, b = np.triu_indices(simplices.shape[1], k=1)
    return np.stack([simplices[:, a].ravel(), simplices[:, b].ravel()], axis=1)


def _cospherical_pairs(pts: np.ndarray, centres: np.ndarray, facet_cos: np.ndarray,
                       tol: float) -> np.ndarray:
    """
    Return the pairs of points co-spherical with a facet beyond its own vertices.

    Pairs of points lying within ``tol`` (chord) on the circumsphere of a facet with
    more co-spherical points than its own vertices.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    radius = np.sqrt(np.maximum(0.0, 2.0 - 2.0 * facet_cos)) + tol
    counts = tree.query_ball_point(centres, radius, return_length=True)
    degenerate = counts > pts.shape[1]
    if not np.any(degenerate):
        return np.zeros((0, 2), dtype=np.int64)
    k = int(counts.max())
    dist, idx = tree.query(centres[degenerate], k=k, distance_upper_bound=float(radius.max()))
    inside = dist <= radius[degenerate, None]
    a, b = np.triu_indices(k, k=1)
    both = inside[:, a] & inside[:, b]
    return np.stack([idx[:, a][both], idx[:, b][both]], axis=1)


def _label_edges(pairs: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Return unique sorted label pairs ``(i < j)`` of point pairs, self-loops removed."""
    lp = np.sort(labels[pairs], axis=1)
    lp = lp[lp[:, 0] != lp[:, 1]]
    return np.unique(lp, axis=0).astype(np.int64)


def _cache_dir() -> Path:
    env = os.environ.get('CAGE_ROS_CACHE_DIR')
    if env:
        return Path(env)
    xdg = os.environ.get('XDG_CACHE_HOME')
    base = Path(xdg) if xdg else Path.home() / '.cache'
    return base / 'cage_ros'


def _load_entry(path: Path, points: np.ndarray, labels: np.ndarray) -> SphereHull | None:
    """
    Return the hull stored in ``path`` if it matches, else None.

    Return the hull stored in ``path`` if it was computed for exactly these points and labels
    (points within 1e-12, labels equal) and is well formed; else None (never an error).
    """
    try:
        with np.load(path, allow_pickle=False) as f:
            stored = f['points']
            if stored.shape != points.shape or not np.allclose(stored, points, rtol=0, atol=1e-12):
                return None
            stored_labels = f['labels']
            if stored_labels.shape != labels.shape or not np.array_equal(stored_labels, labels):
                return None
            edges = f['edges'].astype(np.int64)
            covering = float(f['covering_angle'])
    except Exception:  # noqa: BLE001 - missing, truncated, corrupt (CRC), foreign: recompute
        return None
    n_labels = int(labels.max()) + 1 if len(labels) else 0
    if (
        edges.ndim != 2
        or edges.shape[1] != 2
        or np.any(edges < 0)
        or np.any(edges >= n_labels)
        or np.any(edges[:, 0] >= edges[:, 1])
        or not (math.isfinite(covering) and covering >= 0)
    ):
        return None
    return SphereHull(edges, covering)


def save_hull_entry(path: Path, points: np.ndarray, hull: SphereHull, labels: np.ndarray) -> None:
    """
    Write a hull cache entry atomically.

    The points and labels it belongs to, its edges and covering angle (a reader sees the old file,
    the new one or none, never a part).
    """
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as fh:
            np.savez_compressed(fh, points=points, labels=np.asarray(labels, dtype=np.int64),
                                edges=hull.edges.astype(np.int32),
                                covering_angle=np.float64(hull.covering_angle))
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def hull_cache_digest(points: np.ndarray, labels: np.ndarray) -> str:
    """Return the hash that names the user-cache entry of a hull of ``points`` with ``labels``."""
    h = hashlib.sha1(np.ascontiguousarray(points, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(labels, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def _cached_sphere_hull(name: str, points: np.ndarray, labels: np.ndarray) -> SphereHull:
    """
    Return the :func:`sphere_hull_graph` of ``points``, cached on disk.

    :func:`sphere_hull_graph` of ``points`` (the N sample quaternions or directions; the
    hull is built on ``±points`` when ``labels`` has length 2N), cached on disk.

    Looked up first in the shipped ``data/grids/<name>.npz``, then in the user cache entry
    ``<cache dir>/<name>-<hash of points and labels>.npz``; an entry is used only if it holds
    the same points and labels (see :func:`_load_entry`).  A computed hull is written to the
    user cache (failing to write is not an error).  Loading a cached hull needs no scipy.
    """
    points = np.asarray(points, dtype=float)
    labels = np.asarray(labels, dtype=np.int64)
    full = np.concatenate([points, -points]) if len(labels) == 2 * len(points) else points
    if len(full) < DISK_CACHE_MIN_POINTS:
        return sphere_hull_graph(full, labels)
    try:
        user_path = _cache_dir() / f'{name}-{hull_cache_digest(points, labels)}.npz'
    except (OSError, RuntimeError):  # no home directory
        user_path = None
    for path in (_DATA_DIR / f'{name}.npz', user_path):
        if path is not None and path.is_file():
            entry = _load_entry(path, points, labels)
            if entry is not None:
                return entry
    result = sphere_hull_graph(full, labels)
    if user_path is not None:
        try:
            save_hull_entry(user_path, points, result, labels)
        except OSError:
            pass
    return result


# ---------------------------------------------------------------------------------------
# Nearest-sample queries on S³ with q ≡ −q
# ---------------------------------------------------------------------------------------

class _AntipodalIndex:
    """
    Nearest of a set of unit quaternions under ``q ≡ −q`` (max ``|dot|``).

    A KD-tree on ``{±q}``: for unit vectors the Euclidean nearest is the max dot product.
    """

    def __init__(self, quats: np.ndarray):
        from scipy.spatial import cKDTree

        self.n = len(quats)
        self.tree = cKDTree(np.concatenate([quats, -quats]))

    def query(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        _, idx = self.tree.query(q)
        idx = np.asarray(idx) % self.n
        return idx[0] if single else idx


def _adjacency(n: int, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR (indptr, indices) of the undirected graph with ``edges`` on ``n`` nodes."""
    both = np.concatenate([edges, edges[:, ::-1]])
    order = np.lexsort((both[:, 1], both[:, 0]))
    both = both[order]
    indptr = np.searchsorted(both[:, 0], np.arange(n + 1))
    return indptr, both[:, 1]


class _GraphMixin:
    """``neighbours`` / ``degrees`` from ``edges`` and ``len(quaternions)``."""

    @functools.cached_property
    def _csr(self) -> tuple[np.ndarray, np.ndarray]:
        return _adjacency(len(self.quaternions), self.edges)

    def neighbours(self, i: int) -> np.ndarray:
        """Return the indices of the neighbours of sample ``i`` (sorted)."""
        indptr, indices = self._csr
        return indices[indptr[i]:indptr[i + 1]]

    @property
    def degrees(self) -> np.ndarray:
        """(N,) number of neighbours of each sample."""
        return np.diff(self._csr[0])

    @functools.cached_property
    def rotation_matrices(self) -> np.ndarray:
        """(N, 3, 3) rotation matrices of ``quaternions``."""
        return quat_to_matrix(self.quaternions)


# ---------------------------------------------------------------------------------------
# OrientationGrid
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class OrientationGrid(_GraphMixin):
    """
    A Hopf orientation grid with its Delaunay neighbour graph (build with :func:`grid`).

    Attributes
    ----------
    quaternions : (N, 4) unit quaternions (x, y, z, w), canonical sign.
    base_index, fibre_index : (N,) Hopf coordinates of each sample (see :class:`HopfGrid`).
    base_points : (B, 3) the S² base points; ``R(q_i) @ z == base_points[base_index[i]]``.
    fibre_angles : (F,) spins (rad) about the object z axis.

    Lazily computed (from the 4-D convex hull of ``{±q}``, cached):
    ``edges`` (E, 2) int, ``i < j``; ``covering_radius`` (rad, rotation angle);
    ``rotation_matrices`` (N, 3, 3).

    """

    quaternions: np.ndarray
    base_index: np.ndarray
    fibre_index: np.ndarray
    base_points: np.ndarray
    fibre_angles: np.ndarray

    @property
    def n(self) -> int:
        """Return the number of samples N."""
        return len(self.quaternions)

    def __repr__(self) -> str:
        return f'OrientationGrid(n={self.n})'

    @functools.cached_property
    def _hull(self) -> SphereHull:
        labels = np.concatenate([np.arange(self.n), np.arange(self.n)])
        return _cached_sphere_hull(f'hopf_{self.n}', self.quaternions, labels)

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int: Delaunay neighbours on S³ with ``q ≡ −q``, ``i < j``, unique."""
        return self._hull.edges

    @property
    def covering_radius(self) -> float:
        """
        Return a rigorous upper bound of the distance to the nearest sample.

        Rigorous upper bound (rad) of the rotation angle from any orientation to its
        nearest sample (twice the covering angle of ``{±q}`` on S³).
        """
        return 2.0 * self._hull.covering_angle

    @functools.cached_property
    def _index(self) -> _AntipodalIndex:
        return _AntipodalIndex(self.quaternions)

    def nearest(self, q: np.ndarray) -> np.ndarray:
        """Index of the nearest sample (max ``|q·q_i|``) for ``(4,)`` or ``(M, 4)`` input."""
        return self._index.query(q)


@functools.lru_cache(maxsize=None)
def grid(n: int) -> OrientationGrid:
    """Return the cached :class:`OrientationGrid` of the Hopf grid with ``n`` samples."""
    return OrientationGrid(*hopf_grid(n))


# ---------------------------------------------------------------------------------------
# Symmetry groups
# ---------------------------------------------------------------------------------------

def identity_group() -> np.ndarray:
    """Return the trivial group: ``[[0, 0, 0, 1]]``."""
    return _identity_quat()[None, :]


def _proper_signed_permutations() -> np.ndarray:
    """Return the 24 rotation matrices that permute the coordinate axes up to sign (det +1)."""
    import itertools

    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[np.arange(3), perm] = signs
            if np.linalg.det(m) > 0:
                mats.append(m)
    return np.array(mats)


def box_group(dims) -> np.ndarray:
    """
    Return the rotation symmetry group of a box.

    Quaternions (G, 4) of the proper rotation symmetry group of a box with edge lengths
    ``dims = (a, b, c)`` along the object x, y, z axes, centred at the reference point.

    4 elements (identity and the three half-turns) for distinct edges, 8 when two edges are
    equal (the square-prism group about the odd axis), 24 for a cube.  Edges are equal when
    they agree within 1e-9 relative.  The identity comes first.
    """
    dims = np.asarray(dims, dtype=float).reshape(3)
    if np.any(dims <= 0):
        raise ValueError('box edge lengths must be positive')
    mats = _proper_signed_permutations()
    # m maps axis `perm[i]`-direction to axis i; the box is invariant iff the permutation
    # only exchanges (numerically) equal edges.
    permuted = np.abs(mats) @ dims
    same = np.all(np.abs(permuted - dims) <= 1e-9 * dims.max(), axis=1)
    q = matrix_to_quat(mats[same])
    order = np.argsort(-np.abs(q[:, 3]), kind='stable')  # identity first
    return q[order]


def cube_group() -> np.ndarray:
    """Quaternions (24, 4) of the rotation group of a cube centred at the reference point."""
    return box_group((1.0, 1.0, 1.0))


def _check_group(group: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """
    Validate a finite rotation group and return it canonically signed.

    Validate a finite rotation group given as unit quaternions (closure, identity, no
    repeats, up to sign) and return it canonically signed.
    """
    g = np.asarray(group, dtype=float).reshape(-1, 4)
    g = canonical_sign(g / np.linalg.norm(g, axis=1, keepdims=True))
    gram = np.abs(g @ g.T)
    if np.any(gram[~np.eye(len(g), dtype=bool)] > 1 - tol):
        raise ValueError('the symmetry group lists a rotation twice')
    if not np.any(np.abs(g[:, 3]) > 1 - tol):
        raise ValueError('the symmetry group must contain the identity')
    prods = quat_multiply(g[:, None, :], g[None, :, :]).reshape(-1, 4)
    if np.any(np.max(np.abs(prods @ g.T), axis=1) < 1 - tol):
        raise ValueError('the symmetry quaternions are not closed under multiplication')
    return g


def canonicalise(q: np.ndarray, group: np.ndarray,
                 tol: float = TIE_TOL) -> tuple[np.ndarray, np.ndarray]:
    """
    Canonical class representative of each orientation under ``q ~ q·s`` (s ∈ group).

    The representative is the element of ``{q·s}`` closest to the identity (largest
    ``|w|``); ties within ``tol`` are broken by the largest x, then y, then z of the
    canonically signed candidates — a rule that depends only on the class, so every member
    of a class gets the same representative.

    Returns ``(canonical (M, 4), element index (M,))`` with ``canonical = q·group[index]``
    (canonical sign).  Accepts ``(4,)`` or ``(M, 4)``.
    """
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    g = np.asarray(group, dtype=float)
    cand = canonical_sign(quat_multiply(q[:, None, :], g[None, :, :]))  # (M, G, 4)
    alive = np.ones(cand.shape[:2], dtype=bool)
    for comp in (3, 0, 1, 2):  # w, x, y, z
        vals = np.where(alive, cand[:, :, comp], -np.inf)
        alive &= vals >= vals.max(axis=1, keepdims=True) - tol
    idx = np.argmax(alive, axis=1)
    out = cand[np.arange(len(q)), idx]
    return (out[0], idx[0]) if single else (out, idx)


# ---------------------------------------------------------------------------------------
# Reduced grids
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ReducedGrid(_GraphMixin):
    """
    Orientation classes of a symmetric object (build with :func:`reduce`).

    Attributes
    ----------
    quaternions : (M, 4) one representative per class (x, y, z, w), canonical (closest to
        the identity within its class), canonical sign.
    edges : (E, 2) int, representatives ``i < j`` that are neighbours (see :func:`reduce`).
    covering_radius : rigorous bound (rad, rotation angle) on the rotation from any
        orientation to the nearest orientation equivalent to a representative.
    samples_represented : number of orientation samples the classes stand for (|P| for a
        finite group, N of the source grid for 'axial'/'axial_flip'/'full').
    symmetry : 'finite', 'axial', 'axial_flip' or 'full'.
    group : (G, 4) the finite group (identity for the continuous kinds).
    members : (M·|G|, 4) for 'finite': the effective sample set P, ``P[i·G + g] =
        quaternions[i]·group[g]``; for the axial kinds the source grid samples.
    member_rep : (len(members),) representative of each member.

    """

    quaternions: np.ndarray
    edges: np.ndarray
    covering_radius: float
    samples_represented: int
    symmetry: str
    group: np.ndarray
    members: np.ndarray
    member_rep: np.ndarray
    _axis_dirs: np.ndarray | None = None  # axial kinds: (A, 3) directions, _axis_rep (A,)
    _axis_rep: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Return the number of representatives M."""
        return len(self.quaternions)

    def __repr__(self) -> str:
        return (f'ReducedGrid(symmetry={self.symmetry!r}, n={self.n}, '
                f'samples_represented={self.samples_represented})')

    @functools.cached_property
    def _index(self):
        from scipy.spatial import cKDTree

        if self.symmetry == 'finite':
            return _AntipodalIndex(self.members)
        if self.symmetry in ('axial', 'axial_flip'):
            return cKDTree(self._axis_dirs)
        return None

    def nearest(self, q: np.ndarray) -> np.ndarray:
        """
        Return the representative index of the class nearest to each orientation.

        Orientations ``(4,)``/``(M, 4)``.  Finite group: canonicalise ``q`` over the group, take
        the nearest member of P, return its representative (so ``nearest(q·s) == nearest(q)``
        for every s).  Axial: the base direction nearest to ``R(q) @ z`` (or to ``±R(q) @ z`` for
        'axial_flip').  'full': always 0.
        """
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        if self.symmetry == 'finite':
            canon, _ = canonicalise(q, self.group)
            out = self.member_rep[self._index.query(canon)]
        elif self.symmetry in ('axial', 'axial_flip'):
            _, idx = self._index.query(rotate_z_axis(q))
            out = self._axis_rep[idx]
        else:
            out = np.zeros(len(q), dtype=np.int64)
        return out[0] if single else out

    def class_members(self, i: int) -> np.ndarray:
        """
        Quaternions (K, 4) of the sample-set members of class ``i``.

        (finite: the |G| images ``q_i·s``; axial: the source-grid samples on the fibre(s); full:
        all).
        """
        return self.members[self.member_rep == i]


def _symmetry_key(symmetry) -> tuple:
    if isinstance(symmetry, str):
        return (symmetry,)
    g = np.asarray(symmetry, dtype=float).reshape(-1, 4)
    return ('finite', g.shape, hashlib.sha1(np.ascontiguousarray(g).tobytes()).hexdigest())


#: reduced grids by (grid, symmetry); unbounded, as the grids themselves (a few of each)
_REDUCE_CACHE = Cache()


def reduce(source: OrientationGrid, symmetry) -> ReducedGrid:
    """
    Reduce ``source`` by an object symmetry (cached per grid and symmetry).

    ``symmetry`` is one of:

    * a finite rotation group as quaternions ``(G, 4)`` (:func:`cube_group`,
      :func:`box_group`, :func:`identity_group`).  Keep the samples that are their own
      canonical representative (:func:`canonicalise`); the effective sample set is
      ``P = {q_k·s}``; representatives ``i, j`` are neighbours iff some members are Delaunay
      neighbours in the hull of ``±P``; the covering radius is that of P.
    * ``'axial'`` (continuous symmetry about the object z axis, e.g. a cone): one class
      per base point ``d`` (representative ``q_min(d)``); neighbours from the 3-D hull of
      the base points; covering radius = covering angle of the base points on S² (a tilt
      of the axis by φ is a rotation by φ).
    * ``'axial_flip'`` (about z and a half-turn about a perpendicular axis, e.g. a
      cylinder): as 'axial' with ``d ≡ −d`` (representative: the one with ``z > 0``; on the
      equator ``y > 0``, then ``x > 0``).
    * ``'full'`` (a sphere): one class (the identity), no edges, covering radius 0.
    """
    key = (identity(source), _symmetry_key(symmetry))
    hit = _REDUCE_CACHE.get(key)
    if hit is not None:
        return hit
    if isinstance(symmetry, str):
        builders = {'axial': _reduce_axial, 'axial_flip': _reduce_axial, 'full': _reduce_full}
        if symmetry not in builders:
            raise ValueError(f'unknown symmetry {symmetry!r}: use a (G, 4) group, '
                             "'axial', 'axial_flip' or 'full'")
        result = builders[symmetry](source, symmetry)
    else:
        result = _reduce_finite(source, _check_group(symmetry))
    _REDUCE_CACHE.put(key, result)
    return result


def reduced_cache_name(n: int, group: np.ndarray) -> str:
    """Cache file stem of the hull of the group-reduced sample set of the ``n`` grid."""
    g = canonical_sign(np.asarray(group, dtype=float))
    g = np.round(g, 9) + 0.0  # +0.0 turns -0.0 into 0.0
    g = g[np.lexsort(g.T[::-1])]
    digest = hashlib.sha1(np.ascontiguousarray(g).tobytes()).hexdigest()[:8]
    return f'hopf_{n}_g{len(g)}_{digest}'


def finite_class_members(quaternions: np.ndarray, group: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the representatives and effective sample set of a grid under a finite group.

    Returns ``(reps (M, 4), members (M·G, 4), member_rep (M·G,))``: ``reps`` are the samples
    that are their own canonical representative, ``members[i·G + g] = reps[i]·group[g]``
    (canonical sign) and ``member_rep[i·G + g] = i``.
    """
    _, idx = canonicalise(quaternions, group)
    ident = int(np.argmax(np.abs(group[:, 3])))
    reps = quaternions[idx == ident]
    members = quat_multiply(reps[:, None, :], group[None, :, :]).reshape(-1, 4)
    members = canonical_sign(members / np.linalg.norm(members, axis=1, keepdims=True))
    return reps, members, np.repeat(np.arange(len(reps)), len(group))


def _reduce_finite(source: OrientationGrid, group: np.ndarray) -> ReducedGrid:
    reps, members, member_rep = finite_class_members(source.quaternions, group)
    if len(group) == 1:
        hull = source._hull
    else:
        labels = np.concatenate([member_rep, member_rep])
        hull = _cached_sphere_hull(reduced_cache_name(source.n, group), members, labels)
    return ReducedGrid(reps, hull.edges, 2.0 * hull.covering_angle, len(members), 'finite',
                       group, members, member_rep)


def _axis_representatives(dirs: np.ndarray, flip: bool, tol: float = TIE_TOL) -> np.ndarray:
    """
    For 'axial_flip'.

    True for the direction of each antipodal pair that represents it: the first of its z, y, x
    components with ``|c| > tol`` is positive. All True without flip.
    """
    if not flip:
        return np.ones(len(dirs), dtype=bool)
    comps = dirs[:, [2, 1, 0]]
    first = np.argmax(np.abs(comps) > tol, axis=1)
    return comps[np.arange(len(dirs)), first] > 0


def _reduce_axial(source: OrientationGrid, symmetry: str) -> ReducedGrid:
    flip = symmetry == 'axial_flip'
    dirs = source.base_points
    keep = _axis_representatives(dirs, flip)
    rep_of_dir = np.full(len(dirs), -1)
    rep_of_dir[keep] = np.arange(int(keep.sum()))
    if flip:
        # the partner of each dropped direction is its antipode (HEALPix is antipodal)
        from scipy.spatial import cKDTree

        dist, partner = cKDTree(dirs).query(-dirs[~keep])
        if np.max(dist, initial=0.0) > 1e-9:
            raise ValueError('base points are not antipodally symmetric')
        rep_of_dir[~keep] = rep_of_dir[partner]
        if np.any(rep_of_dir < 0):
            raise ValueError('antipodal pairing failed')
    hull = _cached_sphere_hull(f'hopf_{source.n}_{symmetry}', dirs, rep_of_dir)
    reps = shortest_arc_quat(dirs[keep])
    return ReducedGrid(reps, hull.edges, hull.covering_angle, source.n, symmetry,
                       identity_group(), source.quaternions, rep_of_dir[source.base_index],
                       dirs, rep_of_dir)


def _reduce_full(source: OrientationGrid, symmetry: str) -> ReducedGrid:
    return ReducedGrid(_identity_quat()[None, :], np.zeros((0, 2), dtype=np.int64), 0.0,
                       source.n, 'full', identity_group(), source.quaternions,
                       np.zeros(source.n, dtype=np.int64))
