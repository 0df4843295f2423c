"""Object shapes: the ``shape_msgs/SolidPrimitive`` solids and triangle meshes.

Every shape lives in its own frame with its reference point at the origin; the engine
moves that reference point through the position grid.  Dimensions follow
``shape_msgs/SolidPrimitive`` (metres):

* box ``[x, y, z]`` edge lengths, centred on the origin;
* sphere ``[radius]``, centred;
* cylinder ``[height, radius]``, axis along z, centred;
* cone ``[height, radius]``, axis along z, base at ``z = -height/2``, apex at
  ``z = +height/2`` (the centre of its bounding box is the origin);
* mesh: a closed triangle mesh (STL/OBJ/PLY via trimesh), reference point at the
  centre of its axis-aligned bounding box.

Curved solids (cylinder, cone) are represented for rasterisation by a polytope that
*circumscribes* them with ``CURVED_SIDES`` sides; the sphere is handled exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .geometry import ConvexPiece

#: SolidPrimitive type constants (shape_msgs/SolidPrimitive).
BOX, SPHERE, CYLINDER, CONE, PRISM = 1, 2, 3, 4, 5
PRIMITIVE_NAMES = {BOX: "box", SPHERE: "sphere", CYLINDER: "cylinder", CONE: "cone", PRISM: "prism"}

#: sides of the polygon that circumscribes a cylinder's or cone's circular section
CURVED_SIDES = 24
#: refuse meshes with more triangles than this (time and memory grow with it)
MAX_MESH_TRIANGLES = 20_000


class ShapeError(ValueError):
    """An object description that cannot be used (bad type, dimensions or file)."""


@dataclass(frozen=True)
class ObjectShape:
    """A rigid object in its own frame (metres).

    Attributes
    ----------
    kind : ``'box' | 'sphere' | 'cylinder' | 'cone' | 'mesh'``.
    dimensions : the SolidPrimitive dimensions (empty for meshes).
    parts : convex pieces whose union is the object's surface-or-solid for rasterisation:
        one polytope for box / cylinder / cone, one flat triangle per face for a mesh.
    solid_triangles : (T, 3, 3) triangles of a closed mesh whose *interior* also belongs
        to the object (meshes only; empty otherwise).
    radius : sphere radius (spheres only; 0 otherwise).
    circumradius : largest distance from the reference point to the object (metres).
    inradius : radius of the largest ball about the reference point inside the object.
    symmetry : the object's rotational symmetry, as understood by
        :func:`cage_ros.orientations.reduce`: a (G, 4) array of quaternions (x, y, z, w)
        of a finite group, or ``'axial'``, ``'axial_flip'``, ``'full'``.
    source : human-readable description (``'box 0.020 x 0.020 x 0.020 m'``, a file name).
    """

    kind: str
    dimensions: tuple[float, ...]
    parts: tuple[ConvexPiece, ...]
    circumradius: float
    inradius: float
    symmetry: object
    source: str
    radius: float = 0.0
    solid_triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))

    @property
    def is_sphere(self) -> bool:
        return self.kind == "sphere"

    def vertices(self) -> np.ndarray:
        """All polytope vertices of the object (object frame), for bounding boxes."""
        if self.is_sphere:
            r = self.radius
            return np.array([[s * r, t * r, u * r] for s in (-1, 1) for t in (-1, 1) for u in (-1, 1)])
        return np.concatenate([p.vertices for p in self.parts], axis=0)


def _positive_dims(kind: str, dims, count: int) -> tuple[float, ...]:
    try:
        values = tuple(float(d) for d in dims)
    except (TypeError, ValueError):
        raise ShapeError(f"{kind}: dimensions must be numbers, got {dims!r}") from None
    if len(values) != count:
        raise ShapeError(f"{kind}: expected {count} dimension(s), got {len(values)}: {list(values)}")
    for v in values:
        if not math.isfinite(v) or v <= 0.0:
            raise ShapeError(f"{kind}: dimensions must be finite and > 0 (metres), got {list(values)}")
        if v > 10.0:
            raise ShapeError(f"{kind}: dimension {v} m is larger than 10 m; dimensions are in metres")
    return values


def _circle(radius: float, z: float, sides: int = CURVED_SIDES) -> np.ndarray:
    """Vertices of a regular polygon that circumscribes the circle of ``radius`` at height z."""
    r = radius / math.cos(math.pi / sides)
    a = (np.arange(sides) + 0.5) * (2 * math.pi / sides)
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(sides, z)], axis=1)


def box(dims) -> ObjectShape:
    from .orientations import box_group

    x, y, z = _positive_dims("box", dims, 3)
    half = np.array([x, y, z]) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    piece = ConvexPiece(corners, np.concatenate([np.eye(3), -np.eye(3)]), np.eye(3))
    return ObjectShape("box", (x, y, z), (piece,), float(np.linalg.norm(half)), float(half.min()),
                       box_group((x, y, z)), f"box {x:g} x {y:g} x {z:g} m")


def sphere(dims) -> ObjectShape:
    (r,) = _positive_dims("sphere", dims, 1)
    return ObjectShape("sphere", (r,), (), r, r, "full", f"sphere r={r:g} m", radius=r)


def cylinder(dims) -> ObjectShape:
    h, r = _positive_dims("cylinder", dims, 2)
    pts = np.concatenate([_circle(r, -h / 2), _circle(r, h / 2)])
    piece = ConvexPiece.from_points(pts)
    return ObjectShape("cylinder", (h, r), (piece,), float(np.max(np.linalg.norm(pts, axis=1))),
                       min(r, h / 2), "axial_flip", f"cylinder h={h:g} r={r:g} m")


def cone(dims) -> ObjectShape:
    h, r = _positive_dims("cone", dims, 2)
    pts = np.concatenate([_circle(r, -h / 2), [[0.0, 0.0, h / 2]]])
    piece = ConvexPiece.from_points(pts)
    # inscribed ball about the origin: distance from the origin to the base plane and to
    # the slanted surface (a line from (r, -h/2) to (0, h/2) in the (rho, z) half-plane)
    slant = h * r / (2 * math.hypot(h, r))
    return ObjectShape("cone", (h, r), (piece,), float(np.max(np.linalg.norm(pts, axis=1))),
                       min(h / 2, slant), "axial", f"cone h={h:g} r={r:g} m")


def from_primitive(type_id: int, dims) -> ObjectShape:
    """An object from a ``shape_msgs/SolidPrimitive`` type constant and its dimensions."""
    makers = {BOX: box, SPHERE: sphere, CYLINDER: cylinder, CONE: cone}
    if type_id not in makers:
        name = PRIMITIVE_NAMES.get(type_id, "unknown")
        raise ShapeError(f"unsupported SolidPrimitive type {type_id} ({name}); "
                         "supported: 1 box, 2 sphere, 3 cylinder, 4 cone")
    return makers[type_id](dims)


def from_name(kind: str, dims) -> ObjectShape:
    """An object from a type name (``box|sphere|cylinder|cone``) and its dimensions."""
    by_name = {v: k for k, v in PRIMITIVE_NAMES.items()}
    if kind not in by_name or kind == "prism":
        raise ShapeError(f"unknown object type {kind!r}; expected box, sphere, cylinder, cone or mesh")
    return from_primitive(by_name[kind], dims)


def mesh(path: str | Path, scale: float = 1.0) -> ObjectShape:
    """A closed triangle mesh read from ``path`` (STL, OBJ, PLY …), in metres times ``scale``."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ShapeError(f"mesh file not found: {path}")
    if path.stat().st_size == 0:
        raise ShapeError(f"mesh file is empty: {path}")
    if not (math.isfinite(scale) and scale > 0):
        raise ShapeError(f"mesh scale must be finite and > 0, got {scale}")
    _check_stl_header(path)
    try:
        loaded = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for bad files
        raise ShapeError(f"cannot read mesh {path}: {exc}") from None
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))))
    if len(faces) == 0:
        raise ShapeError(f"mesh {path} has no triangles")
    if len(faces) > MAX_MESH_TRIANGLES:
        raise ShapeError(f"mesh {path} has {len(faces)} triangles; at most {MAX_MESH_TRIANGLES} "
                         "are supported (simplify it first)")
    tris = np.asarray(loaded.vertices, dtype=float)[faces] * scale
    if not np.all(np.isfinite(tris)):
        raise ShapeError(f"mesh {path} has non-finite vertices")
    lo, hi = tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0)
    if np.any(hi - lo <= 0):
        raise ShapeError(f"mesh {path} is flat (zero extent along an axis)")
    tris = tris - (lo + hi) / 2
    return from_triangles(tris, closed=bool(loaded.is_watertight), source=path.name)


def from_triangles(triangles: np.ndarray, closed: bool = True, source: str = "mesh") -> ObjectShape:
    """A mesh object from (T, 3, 3) triangles in its own frame (origin = reference point)."""
    tris = np.asarray(triangles, dtype=float).reshape(-1, 3, 3)
    parts = []
    for t in tris:
        piece = ConvexPiece.from_points(t)
        if len(piece.vertices) >= 2:
            parts.append(piece)
    pts = tris.reshape(-1, 3)
    circum = float(np.max(np.linalg.norm(pts, axis=1)))
    inr = _mesh_inradius(tris) if closed else 0.0
    ident = np.array([[0.0, 0.0, 0.0, 1.0]])
    return ObjectShape("mesh", (), tuple(parts), circum, inr, ident, source,
                       solid_triangles=tris if closed else np.zeros((0, 3, 3)))


def _mesh_inradius(tris: np.ndarray) -> float:
    """Distance from the origin to the surface if the origin is inside, else 0."""
    from .geometry import point_triangle_distance

    if not point_in_mesh(np.zeros((1, 3)), tris)[0]:
        return 0.0
    return float(point_triangle_distance(np.zeros((1, 3)), tris).min())


def point_in_mesh(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Inside test for a closed mesh by ray parity along +z (vectorised over points).

    A ray that grazes an edge or vertex is rare for generic points; the ray is tilted
    by a fixed irrational direction to avoid axis-aligned degeneracies.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    d = np.array([0.1234567, 0.0765432, 1.0])
    d = d / np.linalg.norm(d)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    e1, e2 = b - a, c - a
    pvec = np.cross(d, e2)  # (T, 3)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    inside = np.zeros(len(pts), dtype=bool)
    for start in range(0, len(pts), 4096):
        p = pts[start:start + 4096]
        tvec = p[:, None, :] - a[None]
        u = np.einsum("ptk,tk->pt", tvec, pvec) * inv
        qvec = np.cross(tvec, e1[None])
        v = np.einsum("k,ptk->pt", d, qvec) * inv
        t = np.einsum("ptk,tk->pt", qvec, e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        inside[start:start + 4096] = (hit.sum(axis=1) % 2) == 1
    return inside


def _check_stl_header(path: Path) -> None:
    """Refuse a binary STL whose header claims more triangles than the file can hold."""
    with open(path, "rb") as fh:
        head = fh.read(84)
    if len(head) == 84 and not head[:5].lower().startswith(b"solid"):
        count = int.from_bytes(head[80:84], "little")
        size = path.stat().st_size
        if count > MAX_MESH_TRIANGLES:
            raise ShapeError(f"mesh {path.name}: header claims {count} triangles; at most "
                             f"{MAX_MESH_TRIANGLES} are supported")
        if path.suffix.lower() == ".stl" and 84 + 50 * count > size:
            raise ShapeError(f"mesh {path.name}: header claims {count} triangles but the file "
                             f"holds {(size - 84) // 50}")
