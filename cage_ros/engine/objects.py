"""
Object shapes: the ``shape_msgs/SolidPrimitive`` solids and triangle meshes.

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

from dataclasses import dataclass, field
import math
import os
from pathlib import Path

import numpy as np

from .errors import OneLineError
from .geometry import ConvexPiece

#: SolidPrimitive type constants (shape_msgs/SolidPrimitive).
BOX, SPHERE, CYLINDER, CONE, PRISM = 1, 2, 3, 4, 5
PRIMITIVE_NAMES = {BOX: 'box', SPHERE: 'sphere', CYLINDER: 'cylinder', CONE: 'cone',
                   PRISM: 'prism'}

#: the largest object (m): a dimension, or a mesh's extent along an axis
MAX_DIMENSION = 10.0
#: sides of the polygon that circumscribes a cylinder's or cone's circular section
CURVED_SIDES = 24
#: refuse meshes with more triangles than this (time and memory grow with it)
MAX_MESH_TRIANGLES = 20_000
#: refuse meshes with more vertices than this (a triangle mesh needs at most 3 per triangle)
MAX_MESH_VERTICES = 3 * MAX_MESH_TRIANGLES
#: refuse mesh files larger than this (bytes); 20 000 triangles of ASCII STL take about 5 MB
MAX_MESH_BYTES = 16 * 1024 * 1024
#: mesh file formats read (by file name extension); others are refused
MESH_FORMATS = ('stl', 'obj', 'ply', 'off', 'dae')


class ShapeError(OneLineError, ValueError):
    """
    An object description that cannot be used (bad type, dimensions or file).

    The message is one line (line breaks of wrapped library messages are joined).
    """


@dataclass(frozen=True)
class ObjectShape:
    """
    A rigid object in its own frame (metres).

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
        :func:`cage_ros.engine.orientations.reduce`: a (G, 4) array of quaternions (x, y, z, w)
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
        return self.kind == 'sphere'

    def vertices(self) -> np.ndarray:
        """All polytope vertices of the object (object frame), for bounding boxes."""
        if self.is_sphere:
            r = self.radius
            return np.array([[s * r, t * r, u * r] for s in (-1,
                                                             1) for t in (-1, 1) for u in (-1, 1)])
        return np.concatenate([p.vertices for p in self.parts], axis=0)


def _show(value, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (error messages stay one short line)."""
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a repr that fails must not hide the real error
        text = f'<{type(value).__name__}>'
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _positive_dims(kind: str, dims, count: int) -> tuple[float, ...]:
    try:
        values = tuple(float(d) for d in dims)
    except (TypeError, ValueError, OverflowError):
        raise ShapeError(f'{kind}: dimensions must be finite numbers, got {_show(dims)}') from None
    if len(values) != count:
        raise ShapeError(f'{kind}: expected {count} dimension(s), got {len(values)}: '
                         f'{_show(list(values))}')
    for v in values:
        if not math.isfinite(v) or v <= 0.0:
            raise ShapeError(f'{kind}: dimensions must be finite and > 0 (metres), got '
                             f'{_show(list(values))}')
        if v > MAX_DIMENSION:
            raise ShapeError(f'{kind}: dimension {v} m is larger than {MAX_DIMENSION:g} m; '
                             'dimensions are '
                             'in metres')
    return values


def _circle(radius: float, z: float, sides: int = CURVED_SIDES) -> np.ndarray:
    """Vertices of a regular polygon that circumscribes the circle of ``radius`` at height z."""
    r = radius / math.cos(math.pi / sides)
    a = (np.arange(sides) + 0.5) * (2 * math.pi / sides)
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(sides, z)], axis=1)


def box(dims) -> ObjectShape:
    from .orientations import box_group

    x, y, z = _positive_dims('box', dims, 3)
    half = np.array([x, y, z]) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    piece = ConvexPiece(corners, np.concatenate([np.eye(3), -np.eye(3)]), np.eye(3))
    return ObjectShape('box', (x, y, z), (piece,), float(np.linalg.norm(half)), float(half.min()),
                       box_group((x, y, z)), f'box {x:g} x {y:g} x {z:g} m')


def sphere(dims) -> ObjectShape:
    (r,) = _positive_dims('sphere', dims, 1)
    return ObjectShape('sphere', (r,), (), r, r, 'full', f'sphere r={r:g} m', radius=r)


def cylinder(dims) -> ObjectShape:
    h, r = _positive_dims('cylinder', dims, 2)
    pts = np.concatenate([_circle(r, -h / 2), _circle(r, h / 2)])
    piece = ConvexPiece.from_points(pts)
    return ObjectShape('cylinder', (h, r), (piece,), float(np.max(np.linalg.norm(pts, axis=1))),
                       min(r, h / 2), 'axial_flip', f'cylinder h={h:g} r={r:g} m')


def cone(dims) -> ObjectShape:
    h, r = _positive_dims('cone', dims, 2)
    pts = np.concatenate([_circle(r, -h / 2), [[0.0, 0.0, h / 2]]])
    piece = ConvexPiece.from_points(pts)
    # inscribed ball about the origin: distance from the origin to the base plane and to
    # the slanted surface (a line from (r, -h/2) to (0, h/2) in the (rho, z) half-plane)
    slant = h * r / (2 * math.hypot(h, r))
    return ObjectShape('cone', (h, r), (piece,), float(np.max(np.linalg.norm(pts, axis=1))),
                       min(h / 2, slant), 'axial', f'cone h={h:g} r={r:g} m')


def from_primitive(type_id: int, dims) -> ObjectShape:
    """Return an object from a ``shape_msgs/SolidPrimitive`` type constant and its dimensions."""
    makers = {BOX: box, SPHERE: sphere, CYLINDER: cylinder, CONE: cone}
    if isinstance(type_id, bool) or type_id not in makers:
        name = PRIMITIVE_NAMES.get(type_id, 'unknown')
        raise ShapeError(f'unsupported SolidPrimitive type {type_id} ({name}); '
                         'supported: 1 box, 2 sphere, 3 cylinder, 4 cone')
    return makers[type_id](dims)


def from_name(kind: str, dims) -> ObjectShape:
    """Return an object from a type name (``box|sphere|cylinder|cone``) and its dimensions."""
    by_name = {v: k for k, v in PRIMITIVE_NAMES.items()}
    if kind not in by_name or kind == 'prism':
        raise ShapeError(f'unknown object type {_show(kind)}; expected box, sphere, cylinder, '
                         'cone or mesh')
    return from_primitive(by_name[kind], dims)


def mesh(path: str | Path, scale: float = 1.0) -> ObjectShape:
    """
    Return a closed triangle mesh read from ``path`` (see :func:`read_mesh`).

    In metres times ``scale``, its reference point at the centre of its bounding box.

    Raises
    ------
    ShapeError : see :func:`read_mesh`; also a scale that is not finite and > 0, non-finite
        or flat geometry.

    """
    path = Path(path)
    try:
        if isinstance(scale, (bool, str, bytes)):
            raise TypeError
        scale = float(scale)
    except (TypeError, ValueError, OverflowError):
        raise ShapeError(f'mesh scale must be a finite number > 0, got {_show(scale)}') from None
    if not (math.isfinite(scale) and scale > 0):
        raise ShapeError(f'mesh scale must be finite and > 0, got {scale}')
    vertices, faces, closed = read_mesh_arrays(path, scale)
    return from_triangles(vertices[faces], closed=closed, source=path.name)


def read_mesh_arrays(path: str | Path, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, bool]:
    """
    ``(vertices (V, 3) m, triangles (T, 3) int, closed)`` of a mesh file (:func:`read_mesh`).

    Times ``scale`` and re-centred on the centre of its bounding box — the object :func:`mesh`
    makes, as arrays (``cage-ros call`` sends them as a ``shape_msgs/Mesh``).

    Raises
    ------
    ShapeError : see :func:`read_mesh`; non-finite (after scaling), oversized or flat geometry.

    """
    path = Path(path)
    loaded = read_mesh(path)
    faces = np.asarray(loaded.faces).astype(np.int64)
    tris = _checked_triangles(loaded.vertices, faces, f'mesh {path.name}', scale)
    lo, hi = tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0)
    vertices = np.asarray(loaded.vertices, dtype=float) * scale - (lo + (hi - lo) / 2)
    return vertices, faces, bool(loaded.is_watertight)


@dataclass(frozen=True)
class MeshReport:
    """
    What :func:`from_indexed_mesh` found in a mesh it accepted (for the caller's reply).

    triangles : triangles in the mesh.
    degenerate : triangles of zero area (a repeated vertex, or three collinear vertices);
        the engine keeps such a triangle as the segment it is (its longest edge), or
        ignores it when it is a single point.
    open_edges : edges that belong to one triangle only, or to more than two (after
        merging vertices at the same place); 0 for a closed (watertight) mesh.
    """

    triangles: int
    degenerate: int
    open_edges: int

    @property
    def closed(self) -> bool:
        return self.open_edges == 0

    def notes(self) -> tuple[str, ...]:
        """
        One-line remarks for a reply.

        What the engine does with an open mesh, with degenerate triangles (empty for a clean closed
        mesh).
        """
        out = []
        if not self.closed:
            out.append(f'the mesh is open ({self.open_edges} edges do not join exactly two '
                       'triangles): '
                       'it is taken as a surface without interior (the hand may pass into it '
                       'where it '
                       'is open; no inscribed ball is used)')
        if self.degenerate:
            out.append(f'{self.degenerate} of its {self.triangles} triangles have zero area: each '
                       'is '
                       'kept as the segment it is (a point is ignored)')
        return tuple(out)


def from_indexed_mesh(vertices, faces, source: str = 'mesh') -> tuple[ObjectShape, MeshReport]:
    """
    Return a mesh object from vertices (V, 3) in metres and triangles (T, 3) of vertex indices.

    In the object's own frame: the origin is the reference point (no re-centring).

    The checks of a mesh file (:func:`read_mesh`, :func:`mesh`): 1 to
    :data:`MAX_MESH_TRIANGLES` triangles, at most :data:`MAX_MESH_VERTICES` vertices, indices
    of existing vertices, finite vertices, at most :data:`MAX_DIMENSION` across and not flat.
    Closedness is decided as for files (trimesh's ``is_watertight`` after merging vertices
    at the same place).

    Raises
    ------
    ShapeError : naming ``source`` and saying why.

    """
    import trimesh

    tris = _checked_triangles(vertices, faces, source, 1.0)
    verts = np.asarray(vertices, dtype=float).reshape(-1, 3)
    idx = np.asarray(faces).reshape(-1, 3).astype(np.int64)
    area2 = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    extent = float(np.max(np.ptp(tris.reshape(-1, 3), axis=0)))
    degenerate = int(np.sum(area2 <= 1e-12 * extent * extent))
    merged = trimesh.Trimesh(vertices=verts, faces=idx, process=True)
    edges = np.sort(np.asarray(merged.edges), axis=1)
    if len(edges):
        _, counts = np.unique(edges, axis=0, return_counts=True)
        open_edges = int(np.sum(counts != 2))
    else:
        open_edges = 0
    if not merged.is_watertight and open_edges == 0:
        open_edges = 1  # trimesh's test also needs consistent winding; count it as open
    report = MeshReport(len(tris), degenerate, open_edges)
    closed = bool(merged.is_watertight)
    return from_triangles(tris, closed=closed, source=source), report


def check_mesh_arrays(verts: np.ndarray, faces: np.ndarray, name: str,
                      max_triangles: int | None = None, max_vertices: int | None = None) -> None:
    """
    Check the structure of an indexed triangle mesh.

    Raises :class:`ShapeError` (naming ``name``) unless ``faces`` is (T, 3) integers with 1 <= T <=
    :data:`MAX_MESH_TRIANGLES`, ``verts`` (V, 3) with V <= :data:`MAX_MESH_VERTICES`, every index
    names a vertex and every vertex is finite. ``max_triangles`` / ``max_vertices``: other limits
    (a hand's collision meshes have a memory-based one,
    :data:`cage_ros.model.hand.MAX_HAND_TRIANGLES`).
    """
    tmax = MAX_MESH_TRIANGLES if max_triangles is None else int(max_triangles)
    vmax = MAX_MESH_VERTICES if max_vertices is None else int(max_vertices)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ShapeError(f'{name} has no triangles')
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ShapeError(f'{name}: its vertices are not 3-D points (shape {verts.shape})')
    if len(faces) > tmax:
        raise ShapeError(f'{name} has {len(faces)} triangles; at most {tmax} are '
                         'supported (simplify it first)')
    if len(verts) > vmax:
        raise ShapeError(f'{name} has {len(verts)} vertices; at most {vmax} are '
                         'supported (simplify it first)')
    if faces.dtype.kind not in 'iu':
        raise ShapeError(f'{name}: vertex indices must be integers')
    if faces.min() < 0 or faces.max() >= len(verts):
        bad = int(faces.max()) if faces.max() >= len(verts) else int(faces.min())
        raise ShapeError(f'{name}: a triangle refers to vertex {bad}, which does not exist '
                         f'({len(verts)} vertices)')
    if not np.all(np.isfinite(verts)):
        raise ShapeError(f'{name} has non-finite vertices')


def _checked_triangles(vertices, faces, name: str, scale: float) -> np.ndarray:
    """
    Return the scaled, checked triangles of an indexed mesh.

    (T, 3, 3) triangles in metres (times ``scale``) of a checked indexed mesh
    (:func:`check_mesh_arrays`), refused when non-finite after scaling, more than
    :data:`MAX_DIMENSION` across or flat.
    """
    verts = np.asarray(vertices, dtype=float)
    idx = np.asarray(faces)
    check_mesh_arrays(verts, idx, name)
    with np.errstate(over='ignore', invalid='ignore'):
        tris = verts[idx] * scale
    if not np.all(np.isfinite(tris)):
        raise ShapeError(f'{name}: non-finite vertices (after scale {scale:g})')
    lo, hi = tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0)
    with np.errstate(over='ignore', invalid='ignore'):
        extent = hi - lo
    if not np.all(extent <= MAX_DIMENSION):
        raise ShapeError(f'{name} is {float(np.max(extent)):g} m across (times scale {scale:g}); '
                         f'objects larger than {MAX_DIMENSION:g} m are refused: mesh units are '
                         'metres '
                         '(a mesh in millimetres needs scale: 0.001)')
    if np.any(extent <= 0):
        raise ShapeError(f'{name} is flat (zero extent along an axis)')
    return tris


def from_triangles(triangles: np.ndarray, closed: bool = True,
                   source: str = 'mesh') -> ObjectShape:
    """
    Return a mesh object from (T, 3, 3) triangles in its own frame.

    (origin = reference point).
    """
    tris = np.asarray(triangles, dtype=float).reshape(-1, 3, 3)
    parts = []
    for t in tris:
        try:
            piece = ConvexPiece.from_points(t)
        except Exception:  # noqa: BLE001 - Qhull on a sliver: it is, within rounding, a segment
            d = np.linalg.norm(t[:, None, :] - t[None, :, :], axis=2)
            i, j = np.unravel_index(int(np.argmax(d)), d.shape)
            piece = ConvexPiece.from_points(t[[i, j]])
        if len(piece.vertices) >= 2:
            parts.append(piece)
    pts = tris.reshape(-1, 3)
    circum = float(np.max(np.linalg.norm(pts, axis=1)))
    inr = _mesh_inradius(tris) if closed else 0.0
    ident = np.array([[0.0, 0.0, 0.0, 1.0]])
    return ObjectShape('mesh', (), tuple(parts), circum, inr, ident, source,
                       solid_triangles=tris if closed else np.zeros((0, 3, 3)))


def _mesh_inradius(tris: np.ndarray) -> float:
    """Distance from the origin to the surface if the origin is inside, else 0."""
    from .geometry import point_triangle_distance

    if not point_in_mesh(np.zeros((1, 3)), tris)[0]:
        return 0.0
    return float(point_triangle_distance(np.zeros((1, 3)), tris).min())


def point_in_mesh(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """
    Inside test for a closed mesh by ray parity along +z (vectorised over points).

    A ray that grazes an edge or vertex is rare for generic points; the ray is tilted
    by a fixed irrational direction to avoid axis-aligned degeneracies.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    d = np.array([0.1234567, 0.0765432, 1.0])
    d = d / np.linalg.norm(d)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    e1, e2 = b - a, c - a
    pvec = np.cross(d, e2)  # (T, 3)
    det = np.einsum('ij,ij->i', e1, pvec)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    inside = np.zeros(len(pts), dtype=bool)
    for start in range(0, len(pts), 4096):
        p = pts[start:start + 4096]
        tvec = p[:, None, :] - a[None]
        u = np.einsum('ptk,tk->pt', tvec, pvec) * inv
        qvec = np.cross(tvec, e1[None])
        v = np.einsum('k,ptk->pt', d, qvec) * inv
        t = np.einsum('ptk,tk->pt', qvec, e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        inside[start:start + 4096] = (hit.sum(axis=1) % 2) == 1
    return inside


# --------------------------------------------------------------------------- mesh files
#
# File safety: a mesh file is read whole (at most MAX_MESH_BYTES) by this module, checked
# against the counts its header claims, and only then handed to trimesh as bytes, with no
# resolver: no other file (an OBJ's .mtl, textures, a glTF's buffers) is ever opened.


def _regular_file_size(path: Path, what: str = 'mesh file') -> int:
    """
    Size (bytes) of ``path`` if it is a regular file.

    ShapeError otherwise (no hang on a FIFO or a device, no exception for an impossible name).
    """
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ShapeError(f'{what} not found: {path}') from None
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ShapeError(f'cannot read {what} {_show(str(path))}: {why}') from None
    if stat.S_ISDIR(st.st_mode):
        raise ShapeError(f'{what} {path} is a directory, not a file')
    if not stat.S_ISREG(st.st_mode):
        raise ShapeError(f'{what} {path} is not a regular file')
    return st.st_size


def read_mesh_bytes(path: str | Path) -> tuple[bytes, str]:
    """
    Return ``(bytes, format)`` of a mesh file, refused before reading if it is unfit.

    ``(bytes, format)`` of a mesh file, refused before reading if it is not a regular file,
    empty, larger than :data:`MAX_MESH_BYTES` or not of a format in :data:`MESH_FORMATS`.
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip('.')
    if fmt not in MESH_FORMATS:
        raise ShapeError(f"mesh {path.name}: format {path.suffix or '(no extension)'!r} is not "
                         f"supported (supported: {', '.join('.' + f for f in MESH_FORMATS)})")
    size = _regular_file_size(path)
    if size == 0:
        raise ShapeError(f'mesh file is empty: {path}')
    if size > MAX_MESH_BYTES:
        raise ShapeError(f'mesh {path.name} is {size} bytes; at most {MAX_MESH_BYTES} are '
                         'supported (simplify it first)')
    try:
        with open(path, 'rb') as fh:
            data = fh.read(MAX_MESH_BYTES + 1)
    except OSError as exc:
        raise ShapeError(f'cannot read mesh {path}: {exc.strerror or exc}') from None
    if len(data) > MAX_MESH_BYTES:
        raise ShapeError(f'mesh {path.name} is larger than {MAX_MESH_BYTES} bytes')
    if not data:
        raise ShapeError(f'mesh file is empty: {path}')
    return data, fmt


def _too_many(name: str, what: str, count: int, limit: int, claimed: bool = True) -> ShapeError:
    verb = 'claims' if claimed else 'has'
    return ShapeError(f'mesh {name} {verb} {count} {what}; at most {limit} are supported '
                      '(simplify it first)')


def _check_stl(data: bytes, name: str, tmax: int = MAX_MESH_TRIANGLES,
               vmax: int = MAX_MESH_VERTICES) -> None:
    count = int.from_bytes(data[80:84], 'little') if len(data) >= 84 else None
    if count is not None and len(data) == 84 + 50 * count:  # binary: the size matches the header
        if count > tmax:
            raise _too_many(name, 'triangles in its binary STL header', count, tmax)
        return
    if data[:1024].lstrip()[:5].lower() == b'solid' and b'\0' not in data[:1024]:
        triangles = data.lower().count(b'vertex') // 3  # ASCII: three vertices per facet
        if triangles > tmax:
            raise _too_many(name, 'triangles (ASCII STL)', triangles, tmax, claimed=False)
        return
    if count is None:
        raise ShapeError(f'mesh {name}: not an STL file ({len(data)} bytes: shorter than a binary '
                         'STL header and not ASCII STL)')
    if count > tmax:
        raise _too_many(name, 'triangles in its binary STL header', count, tmax)
    raise ShapeError(f'mesh {name}: binary STL header claims {count} triangles '
                     f'({84 + 50 * count} bytes), but the file has {len(data)} bytes')


def _check_obj(data: bytes, name: str, tmax: int = MAX_MESH_TRIANGLES,
               vmax: int = MAX_MESH_VERTICES) -> None:
    import re

    faces = len(re.findall(rb'(?m)^[ \t]*f[ \t]', data))
    if faces > tmax:
        raise _too_many(name, 'faces (OBJ)', faces, tmax, claimed=False)
    vertices = len(re.findall(rb'(?m)^[ \t]*v[ \t]', data))
    if vertices > vmax:
        raise _too_many(name, 'vertices (OBJ)', vertices, vmax, claimed=False)


def _header_int(token: bytes, name: str, what: str) -> int:
    try:
        value = int(token)
    except ValueError:
        raise ShapeError(f'mesh {name}: malformed {what}: {_show(token)}') from None
    if value < 0:
        raise ShapeError(f'mesh {name}: negative count in {what}: {value}')
    return value


def _check_ply(data: bytes, name: str, tmax: int = MAX_MESH_TRIANGLES,
               vmax: int = MAX_MESH_VERTICES) -> None:
    end = data.find(b'end_header', 0, 65536)
    if not data.startswith(b'ply') or end < 0:
        raise ShapeError(f"mesh {name}: not a PLY file (it must start with 'ply' and have an "
                         "'end_header' line within its first 64 KiB)")
    for line in data[:end].splitlines():
        words = line.split()
        if len(words) >= 3 and words[0] == b'element':
            count = _header_int(words[2], name, 'PLY element count')
            limit = tmax if words[1] == b'face' else vmax
            if count > limit:
                raise _too_many(name, f"{words[1].decode('ascii', 'replace')} elements in its "
                                'PLY header', count, limit)


def _check_off(data: bytes, name: str, tmax: int = MAX_MESH_TRIANGLES,
               vmax: int = MAX_MESH_VERTICES) -> None:
    tokens: list[bytes] = []
    for line in data[:65536].splitlines():
        line = line.split(b'#', 1)[0]
        tokens.extend(line.split())
        if len(tokens) >= 4:
            break
    if not tokens or not tokens[0].endswith(b'OFF'):
        raise ShapeError(f"mesh {name}: not an OFF file (it must start with 'OFF')")
    counts = tokens[1:4]
    if len(counts) < 2:
        raise ShapeError(f'mesh {name}: OFF header has no vertex and face counts')
    vertices = _header_int(counts[0], name, 'OFF vertex count')
    faces = _header_int(counts[1], name, 'OFF face count')
    if faces > tmax:
        raise _too_many(name, 'faces in its OFF header', faces, tmax)
    if vertices > vmax:
        raise _too_many(name, 'vertices in its OFF header', vertices, vmax)


def _check_dae(data: bytes, name: str, tmax: int = MAX_MESH_TRIANGLES,
               vmax: int = MAX_MESH_VERTICES) -> None:
    """
    COLLADA is XML.

    Parse it strictly first (no DTD or entities, no network), and add up the triangle counts its
    primitives claim.
    """
    import re

    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             huge_tree=False)
    try:
        root = etree.fromstring(data, parser=parser)
    except (etree.XMLSyntaxError, ValueError) as exc:
        raise ShapeError(f'mesh {name}: malformed COLLADA XML: {exc}') from None
    if root is None:
        raise ShapeError(f'mesh {name}: empty COLLADA document')
    if root.getroottree().docinfo.internalDTD is not None or any(
        True for _ in root.iter(etree.Entity)
    ):
        raise ShapeError(f'mesh {name}: XML entity / DTD declarations are not allowed in a mesh')
    claimed = 0
    for el in root.iter():
        tag = el.tag if isinstance(el.tag, str) else ''
        if re.sub(r'^\{[^}]*\}', '', tag) in ('triangles', 'polylist', 'polygons', 'tristrips',
                                              'trifans'):
            claimed += _header_int((el.get('count') or '0').encode(), name, 'COLLADA count')
    if claimed > tmax:
        raise _too_many(name, 'triangles in its COLLADA primitives', claimed, tmax)


_HEADER_CHECKS = {'stl': _check_stl, 'obj': _check_obj, 'ply': _check_ply, 'off': _check_off,
                  'dae': _check_dae}


def read_mesh(path: str | Path, max_triangles: int | None = None, max_vertices: int | None = None):
    """
    Return a triangle mesh file as a ``trimesh.Trimesh``, read safely.

    The file must be a regular file of a format in :data:`MESH_FORMATS` (by extension),
    at most :data:`MAX_MESH_BYTES`; the counts its header claims (binary STL triangle count,
    PLY/OFF element counts, COLLADA primitive counts; ASCII STL and OBJ are counted) are
    checked against :data:`MAX_MESH_TRIANGLES` / :data:`MAX_MESH_VERTICES` (or
    ``max_triangles`` / ``max_vertices``) before it is parsed, and the parsed mesh again.
    No other file is opened.

    Raises
    ------
    ShapeError : saying which file and why.

    """
    import io

    path = Path(path)
    data, fmt = read_mesh_bytes(path)
    tmax = MAX_MESH_TRIANGLES if max_triangles is None else int(max_triangles)
    vmax = MAX_MESH_VERTICES if max_vertices is None else int(max_vertices)
    _HEADER_CHECKS[fmt](data, path.name, tmax, vmax)
    import trimesh

    try:
        with np.errstate(all='ignore'):  # overflowing coordinates: refused below, not warned about
            loaded = trimesh.load_mesh(io.BytesIO(data), file_type=fmt, resolver=None,
                                       process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for bad files
        raise ShapeError(f'cannot read mesh {path}: {type(exc).__name__}: '
                         f'{_show(str(exc), 200)}') from None
    faces = np.asarray(getattr(loaded, 'faces', np.zeros((0, 3))))
    verts = np.asarray(getattr(loaded, 'vertices', np.zeros((0, 3))))
    check_mesh_arrays(verts, faces, f'mesh {path}', tmax, vmax)
    return loaded
