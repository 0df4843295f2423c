"""
The general-shape benchmark family of issue 12.

Plates, rods, bricks, a cylinder, meshes and near-critical cubes in the paper hand with perturbed
joints.

    .venv/bin/python bench/general_family.py           # list the scenes (id, object, hand, label)

:func:`family` returns the scenes, always the same ones (a fixed seed, :data:`SEED`).
Every scene is collision-free at its start by the exact test
(:func:`cage_ros.engine.cobstacle.point_in_collision`); a colliding draw is rejected and drawn
again.  Hands: the paper hand (``Hand.paper()``, joints 50/40/40/40°) with either all
joints scaled by one factor in 0.7–1.15 or one to three fingers each changed joint by joint
by up to ±15°.  Objects start near the cage centre (within a few mm of (0, 0, 16–18 mm))
in a random orientation (uniform on SO(3)).

Expected labels and how they are known (``Scene.expected`` / ``Scene.basis``)
------------------------------------------------------------------------------
* **cubes** (paper hand unperturbed): the widest gap of the paper hand is between two
  neighbouring vertical second links, ``g = 2·(0.014 + 0.012·cos 50°)·sin 22.5° =
  16.619 mm`` (docs/MISSION.md).  A cube of edge ``a < g`` escapes face-on between them
  (its 18 mm high window is taller than the cube; the first links end at z = 9.2 mm, the
  third start at 27.2 mm).  For ``a > g`` the cube's inscribed ball (diameter ``a``) cannot
  pass any gap, so the cube is caged whatever its orientation.  Cubes start where their
  circumscribed sphere is free, so any orientation is reachable by turning in place.
  Cubes within ±0.3 mm of ``g`` are flagged ``near_threshold`` and reported separately.
* **orientation-caged** scenes (``orientation_caged``): bricks whose inscribed ball
  escapes (ball diameter = smallest edge < the widest gap of that hand) but that cannot
  turn to pass.  Argument (a plausibility argument, not a proof — see ``basis``): between
  two neighbouring fingers (planes at ±22.5° about the bisector plane) a slab of
  thickness ``a`` (the brick's smallest edge) touches a finger exactly where the finger
  is within ``a/2`` of the bisector plane, i.e. at radius ``ρ <= a / (2 sin 22.5°)``; the
  rest of the window, the *slab window*, is a band of heights ``[z_lo, z_hi]`` (computed
  from the finger polylines of that hand, :func:`slab_window`).  The brick's other two
  edges both exceed that band's height, and the cross-section must also fit the
  gap's narrowing above and below, so no face-on or edge-on passage exists; tilting
  only widens the across-gap extent beyond ``a``.  The evidence that it *is* caged:
  the OMPL peer (bench/ompl_peer.py: RRT and KPIECE1, several seeds) finds no escape in
  a long attack (``make bench`` reports it, and the opt-in slow test attacks every
  certified CAGED scene), and the inscribed ball of the same brick is shown to escape
  (bench/ompl_peer.py prints the ball's certified verdict).  Certified mode now proves all
  three caged (the window-layer proof, ``cage_ros.engine.layer_proof``: a proof, so the label
  is no longer only argued).
* everything else: ``unknown`` a priori.  The bench upgrades a scene to "escapes
  (verified)" when a path for it passed ``cage_ros.engine.escape.verify_path`` (ours or the
  peer's).

The scene ids are stable: ``<kind>-<n>``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
import math
import sys

import numpy as np

#: the generator's seed: the family is a pure function of it
SEED = 12
#: the paper hand's joint angles (rad): 50, 40, 40, 40 degrees for every finger
PAPER_ANGLES = tuple(math.radians(a) for a in (50.0, 40.0, 40.0, 40.0))
#: palm radius and link lengths (m), docs/MISSION.md
PALM_RADIUS = 0.014
LINKS = (0.012, 0.018, 0.012, 0.012)
#: the paper hand's widest gap (m): two neighbouring vertical second links
CRITICAL_GAP = 2 * (PALM_RADIUS + LINKS[0] * math.cos(PAPER_ANGLES[0])) * math.sin(math.pi / 8)
#: cubes within this distance (m) of the critical gap are reported separately
NEAR_THRESHOLD = 0.0003

LABELS = ('escapes', 'caged', 'unknown')


@dataclass(frozen=True)
class Scene:
    """
    One benchmark query.

    Units: metres, radians; quaternion (x, y, z, w).

    kind : ``plate | rod | brick | cylinder | bracket | ring | cube | brick-oc``.
    shape : ``('box', (x, y, z))``, ``('cylinder', (h, r))`` or ``('mesh', name, params)``.
    joints : every actuated joint of the paper hand (name → rad).
    hand_note : how the hand was perturbed (human-readable).
    expected : one of :data:`LABELS`; ``basis`` says how it is known.
    near_threshold : a cube within ±0.3 mm of the critical gap.
    orientation_caged : caged only because the object cannot turn to pass.
    """

    id: str  # noqa: A003 - the scene's name in the tables
    kind: str
    shape: tuple
    joints: tuple[tuple[str, float], ...]
    hand_note: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    expected: str = 'unknown'
    basis: str = ''
    near_threshold: bool = False
    orientation_caged: bool = False

    def joint_map(self) -> dict[str, float]:
        return dict(self.joints)

    def hand_geometry(self):
        return _hand_geometry(self.joints)

    def object(self):  # noqa: A003 - the scene's object, as in a scene file
        return _object(self.shape)

    def describe_object(self) -> str:
        if self.shape[0] == 'box':
            return 'box ' + 'x'.join(f'{d * 1000:g}' for d in self.shape[1]) + ' mm'
        if self.shape[0] == 'cylinder':
            h, r = self.shape[1]
            return f'cylinder h {h * 1000:g} r {r * 1000:g} mm'
        return f'mesh {self.shape[1]}'


def joint_names() -> list[str]:
    return [f'finger{f}_joint{j}' for f in range(8) for j in range(1, 5)]


def finger_angles(joints) -> np.ndarray:
    """(8, 4) joint angles (rad) of a scene's ``joints``."""
    m = dict(joints)
    return np.array([[m[f'finger{f}_joint{j}'] for j in range(1, 5)] for f in range(8)])


@lru_cache(maxsize=256)
def _hand_geometry(joints):
    from cage_ros.model.hand import Hand

    return Hand.paper().geometry(dict(joints))


@lru_cache(maxsize=64)
def _object(shape):
    from cage_ros.engine import objects

    if shape[0] == 'box':
        return objects.box(list(shape[1]))
    if shape[0] == 'cylinder':
        return objects.cylinder(list(shape[1]))
    if shape[0] == 'mesh':
        return objects.from_triangles(mesh_triangles(shape[1], shape[2]), closed=True,
                                      source=f'{shape[1]} (bench/general_family.py)')
    raise ValueError(f'unknown shape {shape!r}')


# ----------------------------------------------------------------------- meshes in code

def _extrude(polygon_xy: np.ndarray, triangles_xy: list[tuple[int, int, int]],
             thickness: float) -> np.ndarray:
    """
    Return a prism over a simple polygon: (T, 3, 3) triangles.

    Return a prism over a simple polygon (counter-clockwise ``polygon_xy``, triangulated by
    ``triangles_xy``), ``thickness`` along z, centred on z = 0: (T, 3, 3) triangles.
    """
    t = thickness / 2
    top = np.column_stack([polygon_xy, np.full(len(polygon_xy), t)])
    bot = np.column_stack([polygon_xy, np.full(len(polygon_xy), -t)])
    tris = []
    for a, b, c in triangles_xy:
        tris.append([top[a], top[b], top[c]])
        tris.append([bot[a], bot[c], bot[b]])
    n = len(polygon_xy)
    for i in range(n):
        j = (i + 1) % n
        tris.append([bot[i], bot[j], top[j]])
        tris.append([bot[i], top[j], top[i]])
    return np.array(tris, float)


def mesh_triangles(name: str, params: tuple) -> np.ndarray:
    """
    Return the closed mesh ``name`` (see :func:`_raw_triangles`).

    Centred on its bounding box.
    """
    tris = _raw_triangles(name, params)
    pts = tris.reshape(-1, 3)
    return tris - (pts.min(axis=0) + pts.max(axis=0)) / 2


def _raw_triangles(name: str, params: tuple) -> np.ndarray:
    """
    Return the closed triangle meshes made in code, centred on their bounding box (metres).

    * ``bracket`` ``(leg_a, leg_b, width, thickness)``: an L-shaped angle bracket — two
      legs of ``leg_a`` and ``leg_b`` (outer lengths) and ``thickness``, ``width`` deep;
    * ``ring`` ``(outer_radius, inner_radius, thickness, sides)``: a thin flat ring (a
      polygonal annulus extruded by ``thickness``).
    """
    if name == 'bracket':
        la, lb, w, t = params
        poly = np.array([[0, 0], [la, 0], [la, t], [t, t], [t, lb], [0, lb]], float)
        tris_xy = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]
        tris = _extrude(poly, tris_xy, w)
    elif name == 'ring':
        ro, ri, t, sides = params
        a = np.arange(int(sides)) * 2 * math.pi / int(sides)
        outer = np.column_stack([ro * np.cos(a), ro * np.sin(a)])
        inner = np.column_stack([ri * np.cos(a), ri * np.sin(a)])
        h = t / 2
        tris = []
        n = int(sides)
        for i in range(n):
            j = (i + 1) % n
            o_i, o_j, i_i, i_j = outer[i], outer[j], inner[i], inner[j]
            up = lambda p: [p[0], p[1], h]  # noqa: E731
            dn = lambda p: [p[0], p[1], -h]  # noqa: E731
            tris += [[up(o_i), up(o_j), up(i_j)], [up(o_i), up(i_j), up(i_i)]]      # top
            tris += [[dn(o_i), dn(i_j), dn(o_j)], [dn(o_i), dn(i_i), dn(i_j)]]      # bottom
            tris += [[dn(o_i), dn(o_j), up(o_j)], [dn(o_i), up(o_j), up(o_i)]]      # outer wall
            tris += [[dn(i_i), up(i_j), dn(i_j)], [dn(i_i), up(i_i), up(i_j)]]      # inner wall
        tris = np.array(tris, float)
    else:
        raise ValueError(f'unknown mesh {name!r}')
    return tris


def solid_pieces(shape) -> list[np.ndarray]:
    """
    Vertex sets (object frame, m) of convex pieces whose union is exactly the object's solid.

    The same solid as :func:`mesh_triangles` bounds, centred the same way. Used by the OMPL peer's
    collision check (bench/ompl_peer.py); boxes and cylinders are one piece (the engine's own
    polytope: ``ObjectShape.parts``).
    """
    if shape[0] != 'mesh':
        return [p.vertices for p in _object(shape).parts]
    name, params = shape[1], shape[2]
    tris = mesh_triangles(name, params)
    raw = _raw_triangles(name, params).reshape(-1, 3)
    shift = (raw.min(axis=0) + raw.max(axis=0)) / 2
    assert np.allclose(tris.reshape(-1, 3), raw - shift)
    pieces = []
    if name == 'bracket':
        la, lb, w, t = params
        for (x0, x1, y0, y1) in ((0, la, 0, t), (0, t, 0, lb)):
            pieces.append(np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1)
                                    for z in (-w / 2, w / 2)], float))
    elif name == 'ring':
        ro, ri, t, sides = params
        n = int(sides)
        a = np.arange(n) * 2 * math.pi / n
        for i in range(n):
            j = (i + 1) % n
            ring = [(ro * math.cos(a[i]), ro * math.sin(a[i])),
                    (ro * math.cos(a[j]), ro * math.sin(a[j])),
                    (ri * math.cos(a[j]), ri * math.sin(a[j])),
                    (ri * math.cos(a[i]), ri * math.sin(a[i]))]
            pieces.append(np.array([[u, v, z] for u, v in ring for z in (-t / 2, t / 2)], float))
    return [p - shift for p in pieces]


# ----------------------------------------------------------------------- geometry helpers

def finger_polyline(angles4, palm_radius=PALM_RADIUS, links=LINKS) -> np.ndarray:
    """(5, 2) points (ρ, z) of one finger in its own plane (m), docs/MISSION.md convention."""
    pts = [(palm_radius, 0.0)]
    elevation, rho, z = 0.0, palm_radius, 0.0
    for length, a in zip(links, angles4):
        elevation += a
        rho += length * math.cos(elevation)
        z += length * math.sin(elevation)
        pts.append((rho, z))
    return np.array(pts)


def slab_window(angles_a, angles_b, thickness: float, samples: int = 2000) -> tuple[float, float]:
    """
    Return the heights of the band in which a slab through a window misses the fingers.

    Heights ``(z_lo, z_hi)`` (m) of the band in which a slab of ``thickness`` centred on
    the bisector plane of two neighbouring fingers misses both fingers' links below and
    above the window (the part of each finger within ``thickness/2`` of the bisector plane:
    radius ``ρ <= thickness / (2 sin 22.5°)``).  ``z_lo``: highest such finger point below
    the window's widest place; ``z_hi``: lowest one above it.  ``(nan, nan)`` if the slab
    touches the fingers everywhere.
    """
    rho_max = thickness / (2 * math.sin(math.pi / 8))
    lo, hi = 0.0, math.inf
    for angles in (angles_a, angles_b):
        pl = finger_polyline(angles)
        t = np.linspace(0.0, 1.0, samples)
        pts = np.concatenate([pl[i] + t[:, None] * (pl[i + 1] - pl[i]) for i in range(4)])
        inside = pts[:, 0] <= rho_max
        k_widest = int(np.argmax(pts[:, 0]))
        if pts[k_widest, 0] <= rho_max:
            return math.nan, math.nan
        below = inside & (np.arange(len(pts)) < k_widest)
        above = inside & (np.arange(len(pts)) > k_widest)
        if below.any():
            lo = max(lo, float(pts[below, 1].max()))
        if above.any():
            hi = min(hi, float(pts[above, 1].min()))
    return lo, hi


def widest_gap(angles: np.ndarray) -> float:
    """
    Return the largest distance between two neighbouring fingers at the same radius (m).

    ``max over neighbouring pairs of 2·min(ρ_a, ρ_b)·sin 22.5°`` at their widest radii.
    """
    best = 0.0
    for f in range(8):
        ra = finger_polyline(angles[f])[:, 0].max()
        rb = finger_polyline(angles[(f + 1) % 8])[:, 0].max()
        best = max(best, 2 * min(ra, rb) * math.sin(math.pi / 8))
    return best


# ----------------------------------------------------------------------- the generator

def _random_quaternion(rng) -> tuple[float, float, float, float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return tuple(float(v) for v in q)


def _joints_scaled(factor: float) -> tuple[tuple[str, float], ...]:
    return tuple((n, PAPER_ANGLES[(int(n[-1]) - 1)] * factor) for n in joint_names())


def _joints_fingers(rng) -> tuple[tuple[tuple[str, float], ...], str]:
    k = int(rng.integers(1, 4))
    fingers = sorted(int(f) for f in rng.choice(8, size=k, replace=False))
    deltas = {}
    for f in fingers:
        for j in range(1, 5):
            deltas[f'finger{f}_joint{j}'] = math.radians(float(rng.uniform(-15.0, 15.0)))
    joints = tuple((n, PAPER_ANGLES[int(n[-1]) - 1] + deltas.get(n, 0.0)) for n in joint_names())
    note = (
        'fingers '
        + ','.join(map(str, fingers))
        + ' changed by '
        + ', '.join(
            f"{math.degrees(deltas[f'finger{f}_joint{j}']):+.0f}"
            for f in fingers
            for j in range(1, 5)
        )
        + '°'
    )
    return joints, note


def _place(rng, joints, shape, centre_z: float, spread: float, random_orientation=True,
           tries: int = 400):
    """Return a collision-free start near ``(0, 0, centre_z)`` (exact test), or None."""
    from cage_ros.engine.cobstacle import point_in_collision
    from cage_ros.engine.rotations import quat_to_matrix

    hand, obj = _hand_geometry(joints), _object(shape)
    for _ in range(tries):
        x = np.array([0.0, 0.0, centre_z]) + rng.uniform(-spread, spread, size=3)
        q = _random_quaternion(rng) if random_orientation else (0.0, 0.0, 0.0, 1.0)
        if not point_in_collision(hand, obj, x, quat_to_matrix(np.array(q))):
            return tuple(float(v) for v in x), q
    return None


def _hand_draw(rng) -> tuple[tuple, str]:
    if rng.random() < 0.5:
        factor = float(rng.uniform(0.7, 1.15))
        return _joints_scaled(factor), f'all joints x{factor:.2f}'
    return _joints_fingers(rng)


#: (kind, shape, how many) of the randomly posed general shapes
GENERAL = (
    ('plate', ('box', (0.030, 0.030, 0.004)), 5),
    ('plate', ('box', (0.025, 0.020, 0.006)), 5),
    ('rod', ('box', (0.006, 0.006, 0.035)), 4),
    ('rod', ('box', (0.008, 0.008, 0.030)), 4),
    ('brick', ('box', (0.012, 0.018, 0.024)), 4),
    ('brick', ('box', (0.010, 0.015, 0.020)), 3),
    ('brick', ('box', (0.014, 0.016, 0.020)), 3),
    ('cylinder', ('cylinder', (0.024, 0.006)), 2),
    ('cylinder', ('cylinder', (0.030, 0.004)), 1),
    ('bracket', ('mesh', 'bracket', (0.020, 0.016, 0.010, 0.003)), 2),
    ('ring', ('mesh', 'ring', (0.010, 0.008, 0.002, 16)), 2),
)
#: cube edges (m), paper hand unperturbed
CUBES = tuple(round(0.0160 + 0.0002 * k, 4) for k in range(7))
#: orientation-caged bricks: (dims, joint scale); see the module docstring
ORIENTATION_CAGED = (
    ((0.0145, 0.0165, 0.020), 1.15),
    ((0.0140, 0.0170, 0.021), 1.15),
    ((0.0145, 0.0160, 0.019), 1.12),
)


def family(seed: int = SEED) -> list[Scene]:
    """Return the benchmark family: 40+ collision-free scenes, a pure function of ``seed``."""
    rng = np.random.default_rng(seed)
    scenes: list[Scene] = []
    counts: dict[str, int] = {}

    def next_id(kind):
        counts[kind] = counts.get(kind, 0) + 1
        return f'{kind}-{counts[kind]}'

    for kind, shape, n in GENERAL:
        made = 0
        while made < n:
            joints, note = _hand_draw(rng)
            spot = _place(rng, joints, shape, centre_z=float(rng.uniform(0.015, 0.019)),
                          spread=0.003)
            if spot is None:
                continue  # this hand leaves no room near the centre: draw another hand
            scenes.append(Scene(next_id(kind), kind, shape, joints, note, *spot))
            made += 1

    paper = _joints_scaled(1.0)
    from cage_ros.engine import objects
    from cage_ros.engine.cobstacle import point_in_collision

    for a in CUBES:
        shape = ('box', (a, a, a))
        circum = objects.sphere([a * math.sqrt(3) / 2])
        while True:
            spot = _place(rng, paper, shape, centre_z=0.018, spread=0.0005)
            if spot is not None and not point_in_collision(_hand_geometry(paper), circum,
                                                           np.array(spot[0]), np.eye(3)):
                break
        near = abs(a - CRITICAL_GAP) <= NEAR_THRESHOLD
        label = 'escapes' if a < CRITICAL_GAP else 'caged'
        basis = (f"geometry: edge {a * 1000:.1f} mm {'<' if a < CRITICAL_GAP else '>'} the paper "
                 "hand's "
                 f'widest gap {CRITICAL_GAP * 1000:.3f} mm between two vertical second links '
                 + ('(face-on it passes)' if a < CRITICAL_GAP else '(its inscribed ball cannot '
                                                                   'pass)')
                 + "; the start's circumscribed sphere is free, so every orientation is reachable")
        scenes.append(Scene(next_id('cube'), 'cube', shape, paper, 'paper hand', *spot,
                            expected=label, basis=basis, near_threshold=near))

    for dims, factor in ORIENTATION_CAGED:
        joints = _joints_scaled(factor)
        shape = ('box', dims)
        angles = finger_angles(joints)
        gap = widest_gap(angles)
        z_lo, z_hi = slab_window(angles[0], angles[1], dims[0])
        while True:
            spot = _place(rng, joints, shape, centre_z=0.017, spread=0.001)
            if spot is not None:
                break
        basis = (f'inscribed ball (diameter {dims[0] * 1000:.1f} mm) < widest gap '
                 f'{gap * 1000:.2f} mm, '
                 f'so the ball escapes; a {dims[0] * 1000:.1f} mm slab between two fingers clears '
                 'them '
                 f'only for z in [{z_lo * 1000:.1f}, {z_hi * 1000:.1f}] mm '
                 f'({(z_hi - z_lo) * 1000:.1f} mm), '
                 f"less than the brick's other edges {dims[1] * 1000:.1f} and "
                 f'{dims[2] * 1000:.1f} mm; '
                 "evidence: the OMPL peer's long attack finds no escape")
        scenes.append(Scene(next_id('brick-oc'), 'brick-oc', shape, joints,
                            f'all joints x{factor:.2f}',
                            *spot, expected='caged', basis=basis, orientation_caged=True))
    return scenes


def by_id(scenes=None) -> dict[str, Scene]:
    return {s.id: s for s in (scenes if scenes is not None else family())}


def main() -> int:
    scenes = family()
    print(f'{len(scenes)} scenes (seed {SEED}); critical gap {CRITICAL_GAP * 1000:.3f} mm')
    for s in scenes:
        flags = ('near-threshold ' if s.near_threshold else '') + (
            'orientation-caged' if s.orientation_caged else ''
        )
        print(f'{s.id:12s} {s.describe_object():30s} {s.hand_note:55s} '
              f'z={s.position[2] * 1000:5.1f} mm '
              f'{s.expected:8s} {flags}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
