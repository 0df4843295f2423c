"""
An independent, finer check of escape paths (for tests; shares no code with the engine).

Scene: a hand made of line segments and convex solid prisms (given by vertices), and a
box-shaped or spherical object.  A path is a list of poses (position, quaternion x, y, z,
w); consecutive poses differ in position only (a straight translation) or orientation only
(the shortest rotation about the object's reference point), as the engine documents.

The motion is sampled densely; every sample is tested with the object *inflated* by the
largest distance any object point can be from its position at the nearest sample.  So a
pass is a proof that the whole continuous motion is collision-free (given exact arithmetic
to the inflation margin), not just a sampled test:

* translation by ``d`` with ``k`` samples: a point is at most ``d / (2k)`` from its place at
  the nearest sample;
* rotation by ``φ`` with ``k`` samples: at most ``r·φ / (2k)`` (``r``: the object's
  circumradius).

Collision tests: a segment against a box by Liang–Barsky clipping in the box's frame; a
convex prism against a box by the separating-axis theorem (face normals of both and cross
products of their edge directions); spheres by exact point–segment and point–polytope
distances (the latter by a small quadratic programme via scipy).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def box_hits_segments(center, rot, half, seg_a, seg_b) -> np.ndarray:
    """Liang–Barsky: does each segment [a_i, b_i] (world) meet the box?  (touching counts)."""
    p0 = (seg_a - center) @ rot          # segment starts in the box frame
    d = (seg_b - seg_a) @ rot
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    hit = np.ones(len(p0), dtype=bool)
    for k in range(3):
        dk, pk, hk = d[:, k], p0[:, k], half[k]
        par = np.abs(dk) < 1e-300
        hit &= ~(par & ((pk < -hk) | (pk > hk)))
        with np.errstate(divide='ignore', invalid='ignore'):
            ta = (-hk - pk) / dk
            tb = (hk - pk) / dk
        lo = np.where(par, -np.inf, np.minimum(ta, tb))
        hi = np.where(par, np.inf, np.maximum(ta, tb))
        t0 = np.maximum(t0, lo)
        t1 = np.minimum(t1, hi)
    return hit & (t0 <= t1)


def _unit_rows(v):
    v = np.asarray(v, float).reshape(-1, 3)
    n = np.linalg.norm(v, axis=1)
    return v[n > 1e-12] / n[n > 1e-12, None]


def box_hits_prism(center, rot, half, prism_vertices, prism_normals, prism_edges) -> bool:
    """Separating-axis test between the box and a convex polytope (touching counts)."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    box_pts = corners @ rot.T + center
    box_axes = rot.T  # rows: the box's face normals = edge directions
    axes = [box_axes, prism_normals]
    cross = np.cross(box_axes[:, None, :], prism_edges[None, :, :]).reshape(-1, 3)
    axes.append(cross)
    for ax in _unit_rows(np.concatenate(axes)):
        a = box_pts @ ax
        b = prism_vertices @ ax
        if a.max() < b.min() or b.max() < a.min():
            return False  # separated along this axis
    return True


def point_polytope_distance(p, vertices) -> float:
    """Distance from ``p`` to conv(vertices): min |p − V^T λ|², λ in the simplex (SLSQP)."""
    from scipy.optimize import minimize

    v = np.asarray(vertices, float)
    k = len(v)

    def fun(lam):
        return float(np.sum((lam @ v - p) ** 2))

    def jac(lam):
        return 2 * v @ (lam @ v - p)

    res = minimize(fun, np.full(k, 1.0 / k), jac=jac, method='SLSQP', bounds=[(0, 1)] * k,
                   constraints=[{'type': 'eq', 'fun': lambda lam: lam.sum() - 1,
                                 'jac': lambda lam: np.ones(k)}],
                   options={'ftol': 1e-16, 'maxiter': 500})
    return math.sqrt(max(res.fun, 0.0))


class Scene:
    """The hand (segments + convex prisms) and the object (box half-extents, or a radius)."""

    def __init__(self, segments, prisms, half=None, radius=None):
        self.seg_a = np.array([s[0] for s in segments], float)
        self.seg_b = np.array([s[1] for s in segments], float)
        self.prisms = []
        for verts in prisms:
            from scipy.spatial import ConvexHull

            verts = np.asarray(verts, float)
            hull = ConvexHull(verts)
            normals = _unit_rows(hull.equations[:, :3])
            edges = []
            for simplex in hull.simplices:
                for i in range(3):
                    edges.append(verts[simplex[(i + 1) % 3]] - verts[simplex[i]])
            self.prisms.append((verts, normals, _unit_rows(np.array(edges))))
        self.half = None if half is None else np.asarray(half, float)
        self.radius = radius
        pts = [self.seg_a, self.seg_b] + [p[0] for p in self.prisms]
        allp = np.concatenate(pts)
        self.lo, self.hi = allp.min(axis=0), allp.max(axis=0)

    @property
    def circumradius(self) -> float:
        return float(np.linalg.norm(self.half)) if self.half is not None else float(self.radius)

    def collides(self, x, rot, inflate: float) -> bool:
        if self.half is not None:
            half = self.half + inflate
            if np.any(box_hits_segments(x, rot, half, self.seg_a, self.seg_b)):
                return True
            return any(box_hits_prism(x, rot, half, *p) for p in self.prisms)
        r = self.radius + inflate
        x = np.asarray(x, float)
        if np.any(_dist_to_segments(x, self.seg_a, self.seg_b) <= r):
            return True
        for verts, _, _ in self.prisms:
            lo, hi = verts.min(axis=0), verts.max(axis=0)
            if np.linalg.norm(np.maximum(np.maximum(lo - x, x - hi), 0.0)) > r:
                continue  # farther than r from the prism's bounding box
            if point_polytope_distance(x, verts) <= r:
                return True
        return False


def _dist_to_segments(x, a, b):
    ab = b - a
    t = np.clip(np.einsum('ij,ij->i', x - a, ab) / np.einsum('ij,ij->i', ab, ab), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * ab), axis=1)


def check_path(scene: Scene, path, start=None, spacing: float = 2e-5,
               require_exit: bool = True) -> tuple[bool, str]:
    """
    Dense, inflated check of a whole path; ``(ok, why)``.

    ``require_exit``: the last pose must have the object's bounding sphere clear of the hand's
    bounding box.
    """
    if len(path) < 2:
        return False, 'fewer than two poses'
    if start is not None:
        if not np.array_equal(np.asarray(path[0][0], float), np.asarray(start[0], float)):
            return False, 'the path does not start at the start position'
        qa, qb = np.asarray(path[0][1], float), np.asarray(start[1], float)
        if abs(abs(float(qa @ qb)) - 1.0) > 1e-12:
            return False, 'the path does not start at the start orientation'
    for k in range(len(path) - 1):
        (xa, qa), (xb, qb) = path[k], path[k + 1]
        xa, xb = np.asarray(xa, float), np.asarray(xb, float)
        ra, rb = Rotation.from_quat(qa), Rotation.from_quat(qb)
        angle = (ra.inv() * rb).magnitude()
        moved = float(np.linalg.norm(xb - xa))
        if moved > 0 and angle > 1e-12:
            return False, f'step {k} moves and turns at once'
        reach = moved + scene.circumradius * angle
        n = max(1, int(math.ceil(reach / spacing)))
        inflate = reach / (2 * n) + 1e-12
        ts = np.linspace(0.0, 1.0, n + 1)
        if angle > 1e-12:
            rots = Slerp([0.0, 1.0], Rotation.concatenate([ra, rb]))(ts).as_matrix()
            xs = np.repeat(xa[None], len(ts), axis=0)
        else:
            rots = np.repeat(ra.as_matrix()[None], len(ts), axis=0)
            xs = xa + ts[:, None] * (xb - xa)
        for x, r in zip(xs, rots):
            if scene.collides(x, r, inflate):
                return False, f'step {k} collides (inflation {inflate:.2e} m) at {x}'
    if not require_exit:
        return True, ''
    x_last = np.asarray(path[-1][0], float)
    gap = np.maximum(np.maximum(scene.lo - x_last, x_last - scene.hi), 0.0)
    if float(np.linalg.norm(gap)) <= scene.circumradius:
        return False, "the last pose is not clear of the hand's bounding box"
    return True, ''


def paper_hand_scene(angles_deg=(50.0, 40.0, 40.0, 40.0), palm_thickness=0.002,
                     half=None, radius=None, links=(0.012, 0.018, 0.012, 0.012),
                     palm_radius=0.014) -> Scene:
    """
    Return the paper's hand built from its description (docs/MISSION.md), not from the engine.

    ``angles_deg``: the four joint angles of every finger, or an (8, 4) array per finger.
    """
    segments = []
    angles = np.asarray(angles_deg, float)
    angles = np.broadcast_to(angles, (8, 4)) if angles.ndim == 1 else angles.reshape(8, 4)
    for f in range(8):
        phi = f * math.pi / 4
        radial = np.array([math.cos(phi), math.sin(phi), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        p = palm_radius * radial
        elevation = 0.0
        for length, a in zip(links, angles[f]):
            elevation += math.radians(a)
            q = p + length * (math.cos(elevation) * radial + math.sin(elevation) * up)
            segments.append((p.copy(), q.copy()))
            p = q
    octagon = [palm_radius * np.array([math.cos(f * math.pi / 4), math.sin(f * math.pi / 4), 0.0])
               for f in range(8)]
    t = palm_thickness / 2
    prism = [v + [0, 0, t] for v in octagon] + [v - [0, 0, t] for v in octagon]
    return Scene(segments, [prism], half=half, radius=radius)
