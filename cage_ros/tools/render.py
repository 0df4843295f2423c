"""
Pictures of a caging query: ``cage-ros render SCENE.yaml -o OUT.png`` (issue 8).

Two pictures, both headless (matplotlib's Agg backend, selected inside the functions so that
importing this module or :mod:`cage_ros.tools.cli` never touches a display):

* :func:`render_scene` — the hand, the object at its pose, the caged region (the union over
  orientations of the object's component, as in the paper's Figure 5) and the escape path,
  from three viewpoints (3-D perspective, top view x-y, side view x-z), verdict in the title;
* :func:`render_slice` — a 2-D cut at height ``z`` through the C-space slice of ONE
  orientation (the start orientation): blocked voxels grey, free components coloured by
  component (6-connected labels of the 3-D slice, so colours mean 3-D components), the
  start position marked.

Units: metres in the data, millimetres on the axes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..engine.errors import CageError

MM = 1000.0  # axes are drawn in millimetres

HAND_COLOUR = '#1f3b73'
OBJECT_COLOUR = '#d62728'
CAGED_COLOUR = '#2ca02c'
PATH_COLOUR = '#ff7f0e'
#: the viewpoints of the overview picture: (title, kind, axes) — kind '3d' or a 2-D projection
VIEWS = (('perspective', '3d', None), ('top view (x-y)', '2d', (0, 1)),
         ('side view (x-z)', '2d', (0, 2)))


class RenderError(CageError, ValueError):
    """A render request that cannot be honoured (bad slice spec, slice outside the box …)."""


# --------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------


def _hull_edges(vertices: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Edges (pairs of points) of the convex hull of ``vertices`` (V, 3), for wireframes."""
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    if len(v) <= 1:
        return []
    if len(v) == 2:
        return [(v[0], v[1])]
    from ..engine.geometry import ConvexPiece, piece_triangles

    try:
        piece = ConvexPiece.from_points(v)
        if piece.is_segment or len(piece.vertices) < 3:
            return [(piece.vertices[0], piece.vertices[-1])]
        if len(piece.face_normals) == 2:  # flat polygon, vertices in hull order
            pv = piece.vertices
            return [(pv[i], pv[(i + 1) % len(pv)]) for i in range(len(pv))]
        tris = piece_triangles(piece)
    except Exception:  # degenerate input: fall back to a polyline
        return [(v[i], v[i + 1]) for i in range(len(v) - 1)]
    # keep only true polytope edges: drop triangulation diagonals (coplanar neighbours)
    from collections import defaultdict

    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    owners: dict = defaultdict(list)
    keys = {}
    for t, tri in enumerate(tris):
        for i in range(3):
            a, b = tri[i], tri[(i + 1) % 3]
            ka, kb = tuple(np.round(a, 12)), tuple(np.round(b, 12))
            key = (min(ka, kb), max(ka, kb))
            owners[key].append(t)
            keys[key] = (a, b)
    edges = []
    for key, ts in owners.items():
        if len(ts) != 2 or abs(float(np.dot(normals[ts[0]], normals[ts[1]]))) < 1.0 - 1e-9:
            edges.append(keys[key])
    return edges


def object_edges(obj, position, quaternion) -> list[tuple[np.ndarray, np.ndarray]]:
    """Return the object's wireframe (pairs of points, metres, hand base frame) at a pose."""
    from ..engine.rotations import quat_to_matrix

    r = quat_to_matrix(np.asarray(quaternion, dtype=float))
    p = np.asarray(position, dtype=float)
    if obj.is_sphere:  # three great circles
        a = np.linspace(0, 2 * np.pi, 33)
        c, s, z = np.cos(a) * obj.radius, np.sin(a) * obj.radius, np.zeros_like(a)
        edges = []
        for ring in (np.stack([c, s, z], 1), np.stack([c, z, s], 1), np.stack([z, c, s], 1)):
            w = ring @ r.T + p
            edges += [(w[i], w[i + 1]) for i in range(len(w) - 1)]
        return edges
    parts = obj.parts if obj.kind != 'mesh' else obj.parts[:4000]
    edges = []
    if obj.kind == 'mesh':  # one flat triangle per face: draw the triangles' edges
        for part in parts:
            v = part.vertices @ r.T + p
            edges += [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]
        return edges
    for part in parts:
        edges += _hull_edges(part.vertices @ r.T + p)
    return edges


def hand_segments(hand_geometry) -> tuple[list, list]:
    """``(lines, solids)``: segments as point pairs, solid pieces as their hull edges."""
    lines, solids = [], []
    for piece in hand_geometry.pieces:
        if piece.is_segment:
            lines.append((piece.vertices[0], piece.vertices[1]))
        else:
            solids += _hull_edges(piece.vertices)
    return lines, solids


def _sample_path(path, count: int = 5) -> list[int]:
    if not path:
        return []
    n = len(path)
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, min(count, n))})


# --------------------------------------------------------------------------------------
# the overview picture
# --------------------------------------------------------------------------------------


def _draw_edges(ax, edges, dims, **style) -> None:
    if not edges:
        return
    first = True
    for a, b in edges:
        pts = np.stack([a, b]) * MM
        kw = dict(style)
        if not first:
            kw.pop('label', None)
        first = False
        if dims is None:
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], **kw)
        else:
            ax.plot(pts[:, dims[0]], pts[:, dims[1]], **kw)


def _draw_spheres(ax, spheres, dims) -> None:
    import matplotlib.patches as mpatches

    for sph in np.asarray(spheres).reshape(-1, 4):
        c, rad = sph[:3] * MM, sph[3] * MM
        if dims is None:
            u, v = np.mgrid[0:2 * np.pi:12j, 0:np.pi:7j]
            ax.plot_wireframe(c[0] + rad * np.cos(u) * np.sin(v),
                              c[1] + rad * np.sin(u) * np.sin(v),
                              c[2] + rad * np.cos(v), color=HAND_COLOUR, linewidth=0.4)
        else:
            ax.add_patch(mpatches.Circle((c[dims[0]], c[dims[1]]), rad, fill=False,
                                         color=HAND_COLOUR))


def render_scene(scene, result, out: str | Path, *, dpi: int = 110,
                 max_points: int = 20000) -> Path:
    """
    Write the overview PNG of ``(scene, result)``.

    (from :func:`cage_ros.tools.common.run_scene`).
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    hand = scene.geometry()
    lines, solids = hand_segments(hand)
    obj_edges = object_edges(scene.obj, scene.position, scene.orientation)
    caged = None if result.caged_voxels is None else np.asarray(result.caged_voxels,
                                                                float).reshape(-1, 3)
    if caged is not None and len(caged) > max_points:  # evenly subsampled, like the markers
        caged = caged[np.linspace(0, len(caged) - 1, max_points).astype(int)]
    path = list(result.escape_path or [])
    path_points = np.array([np.asarray(p, float) for p, _q in path]).reshape(-1, 3)
    ghosts = [object_edges(scene.obj, path[i][0], path[i][1]) for i in _sample_path(path)[1:]]

    # the region shown: the hand, the object, and the path (which ends outside the hand)
    pts = [np.concatenate([np.stack(e) for e in (lines + solids + obj_edges)], axis=0)] if (
        lines or solids or obj_edges) else []
    if len(path_points):
        pts.append(path_points)
    allp = np.concatenate(pts, axis=0) * MM
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2 * 1.1 + 1.0

    fig = plt.figure(figsize=(15, 5.4))
    cert = 'certified' if result.certified else 'not certified'
    fig.suptitle(f'{result.verdict.name} ({cert}, {result.mode} mode) - {scene.obj.source} at '
                 f"({', '.join(f'{v * MM:.1f}' for v in scene.position)}) mm"
                 + (f' - {scene.source.name}' if scene.source is not None else ''), fontsize=12)
    for col, (title, kind, dims) in enumerate(VIEWS):
        if kind == '3d':
            ax = fig.add_subplot(1, 3, col + 1, projection='3d')
        else:
            ax = fig.add_subplot(1, 3, col + 1)
        _draw_edges(ax, lines, dims, color=HAND_COLOUR, linewidth=2.2, label='hand')
        _draw_edges(ax, solids, dims, color=HAND_COLOUR, linewidth=1.0, alpha=0.6,
                    label=None if lines else 'hand')
        _draw_spheres(ax, hand.spheres, dims)
        if caged is not None and len(caged):
            c = caged * MM
            if dims is None:
                ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=2, color=CAGED_COLOUR, alpha=0.15,
                           depthshade=False,
                           label=f'caged region ({len(result.caged_voxels)} voxels)')
            else:
                ax.scatter(c[:, dims[0]], c[:, dims[1]], s=9, color=CAGED_COLOUR, alpha=0.06,
                           marker='s',
                           linewidths=0, label=f'caged region ({len(result.caged_voxels)} voxels)')
        _draw_edges(ax, obj_edges, dims, color=OBJECT_COLOUR, linewidth=1.6, label='object')
        for g in ghosts:
            _draw_edges(ax, g, dims, color=PATH_COLOUR, linewidth=0.8, alpha=0.6)
        if len(path_points):
            p = path_points * MM
            if dims is None:
                ax.plot(p[:, 0], p[:, 1], p[:, 2], '-o', color=PATH_COLOUR, markersize=3,
                        linewidth=2,
                        label=f'escape path ({len(path)} poses)')
            else:
                ax.plot(p[:, dims[0]], p[:, dims[1]], '-o', color=PATH_COLOUR, markersize=3,
                        linewidth=2,
                        label=f'escape path ({len(path)} poses)')
        names = 'xyz'
        if dims is None:
            for setter, i in ((ax.set_xlim, 0), (ax.set_ylim, 1), (ax.set_zlim, 2)):
                setter(centre[i] - half, centre[i] + half)
            ax.set_xlabel('x [mm]')
            ax.set_ylabel('y [mm]')
            ax.set_zlabel('z [mm]')
            ax.view_init(elev=28, azim=-55)
            try:
                ax.set_box_aspect((1, 1, 1))
            except AttributeError:  # old matplotlib
                pass
        else:
            ax.set_xlim(centre[dims[0]] - half, centre[dims[0]] + half)
            ax.set_ylim(centre[dims[1]] - half, centre[dims[1]] + half)
            ax.set_aspect('equal')
            ax.set_xlabel(f'{names[dims[0]]} [mm]')
            ax.set_ylabel(f'{names[dims[1]]} [mm]')
            ax.grid(True, linewidth=0.3)
        ax.set_title(title, fontsize=10)
        if col == 0:
            leg = ax.legend(loc='upper left', fontsize=8)
            for h in getattr(leg, 'legend_handles', getattr(leg, 'legendHandles', [])):
                try:
                    h.set_alpha(1.0)
                except AttributeError:
                    pass
    fig.subplots_adjust(left=0.03, right=0.98, bottom=0.1, top=0.88, wspace=0.28)
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------------------
# the slice picture
# --------------------------------------------------------------------------------------


def parse_slice(spec: str) -> float:
    """``'z=0.015'`` → 0.015 (metres).  Only horizontal cuts (z) are supported."""
    text = str(spec).strip().replace(' ', '')
    axis, sep, value = text.partition('=')
    if not sep or axis.lower() != 'z':
        raise RenderError(f'--slice must look like z=0.015 (metres), got {spec!r}')
    try:
        z = float(value)
    except ValueError:
        raise RenderError(f'--slice height must be a number in metres, got {value!r}') from None
    if not np.isfinite(z):
        raise RenderError(f'--slice height must be finite, got {value!r}')
    return z


def slice_labels(scene, z: float):
    """
    ``(grid, blocked2d, labels2d, k, start_label, start_escapes)`` at height z..

    The start orientation's C-space slice is rasterised on the scene's position grid;
    ``labels2d`` holds 6-connected labels of its 3-D free space (0 = blocked), cut at the
    voxel layer ``k`` that holds ``z``.  ``start_label`` is the 3-D label of the start
    position's voxel (``None`` outside the box, 0 if blocked) and ``start_escapes`` whether
    that component touches the box boundary at this one orientation.  Raises :class:`RenderError`
    if z is outside the box.
    """
    from ..engine.cobstacle import rasterize
    from ..engine.rotations import quat_to_matrix
    from ..engine.query import make_voxel_grid

    hand = scene.geometry()
    grid = make_voxel_grid(hand, scene.obj, scene.grid)
    k = int(np.floor((z - grid.origin[2]) / grid.voxel_size))
    if not 0 <= k < grid.shape[2]:
        raise RenderError(f'--slice z={z} m is outside the position box '
                          f'[{grid.origin[2]:.4f}, {grid.upper[2]:.4f}] m')
    blocked = rasterize(hand, scene.obj, quat_to_matrix(scene.orientation), grid)
    try:
        import cc3d

        labels = cc3d.connected_components((~blocked).astype(np.uint8), connectivity=6)
    except ImportError:  # scipy's labelling gives the same 6-connected components
        from scipy import ndimage

        labels, _ = ndimage.label(~blocked)
    labels = np.asarray(labels)
    start = grid.index_of(scene.position)
    start_label = None if start is None else int(labels[start])
    start_escapes = False
    if start_label:
        faces = (labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0],
                 labels[:, :, -1])
        start_escapes = any(bool(np.any(f == start_label)) for f in faces)
    return grid, blocked[:, :, k], labels[:, :, k], k, start_label, start_escapes


def render_slice(scene, result, z: float, out: str | Path, *, dpi: int = 110) -> Path:
    """Write the 2-D slice PNG at height ``z`` (metres) through the start orientation."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    grid, blocked, labels, k, start_label, start_escapes = slice_labels(scene, z)
    present = np.unique(labels[labels > 0])
    # renumber the components seen in this cut 1..n; colour each, blocked = grey
    compact = np.zeros_like(labels, dtype=np.int64)
    for i, lab in enumerate(present, start=1):
        compact[labels == lab] = i
    n = len(present)
    base = plt.get_cmap('tab10')
    colours = [(0.55, 0.55, 0.55, 1.0)] + [base(i % 10) for i in range(n)]
    cmap = ListedColormap(colours)

    ext = [grid.origin[0] * MM, grid.upper[0] * MM, grid.origin[1] * MM, grid.upper[1] * MM]
    fig, ax = plt.subplots(figsize=(7.5, 7))
    ax.imshow(compact.T, origin='lower', extent=ext, cmap=cmap, vmin=-0.5, vmax=n + 0.5,
              interpolation='nearest')
    # the hand's segments, projected, for orientation
    lines, solids = hand_segments(scene.geometry())
    _draw_edges(ax, lines, (0, 1), color='black', linewidth=0.8, alpha=0.5)
    _draw_edges(ax, object_edges(scene.obj, scene.position, scene.orientation), (0, 1),
                color=OBJECT_COLOUR, linewidth=1.0, linestyle='--')
    ax.plot(scene.position[0] * MM, scene.position[1] * MM, '*', color='white',
            markeredgecolor='black',
            markersize=14, label='start position')
    zc = grid.axis_centres(2)[k]
    if start_label is None:
        start_note = 'start position outside the box'
    elif start_label == 0:
        start_note = 'start voxel blocked at this orientation'
    else:
        where = ('reaches the box boundary' if start_escapes else 'stays inside the hand')
        start_note = f'start component {where} at this orientation'
        if start_label in present:
            start_note += f' (colour {int(np.searchsorted(present, start_label)) + 1} here)'
    ax.set_title(f'C-space slice at z = {zc * MM:.1f} mm, start orientation '
                 f'{np.round(scene.orientation, 3).tolist()}\n'
                 f'{n} free component(s) in this cut, coloured by 3-D component; grey: blocked\n'
                 f'{start_note}; overall verdict {result.verdict.name}'
                 f" ({'certified' if result.certified else 'not certified'})", fontsize=9)
    ax.set_xlabel('x [mm] (object reference point)')
    ax.set_ylabel('y [mm]')
    ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------


def cmd_render(args) -> int:
    import sys

    from ..model.description import options_from_args
    from ..model.scene import SceneError
    from .common import Progress, run_scene

    z = None
    if args.slice is not None:
        try:
            z = parse_slice(args.slice)
        except RenderError as exc:
            raise SceneError(str(exc)) from None
    out = Path(args.output)
    if not out.parent.is_dir():
        raise SceneError(f'output directory does not exist: {out.parent}')
    progress = Progress(f'checking {Path(args.scene).name}',
                        enabled=None if not args.quiet else False)
    try:
        scene, result = run_scene(args.scene, args.mode, args.orientations, progress,
                                  options_from_args(args))
    finally:
        progress.close()
    try:
        if z is None:
            render_scene(scene, result, out)
        else:
            render_slice(scene, result, z, out)
    except RenderError as exc:
        raise SceneError(str(exc)) from None
    cert = 'certified' if result.certified else 'not certified'
    print(f'{result.verdict.name} ({cert}): wrote {out}', file=sys.stdout)
    return 0


def add_parser(sub) -> argparse.ArgumentParser:
    """
    Register ``cage-ros render`` on the subparsers ``sub``.

    ``sub``: those of :func:`cage_ros.tools.cli.build_parser`.
    """
    p = sub.add_parser('render',
                       help='draw the hand, the object, the caged region and the escape path to a '
                            'PNG')
    p.add_argument('scene', help='scene YAML file (see README: scene file schema)')
    p.add_argument('-o', '--output', required=True, help='the PNG to write')
    p.add_argument('--mode', choices=('nominal', 'certified'), help="override the scene's mode")
    p.add_argument('--orientations', type=int,
                   help='override grid.orientations (72, 576, 4608, 36864)')
    p.add_argument('--slice', metavar='z=Z',
                   help='instead: a 2-D cut at height Z (metres) through the start '
                   "orientation's C-space slice, free components coloured by component")
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    from ..model.description import add_arguments

    add_arguments(p)  # --package NAME=DIR, --xacro-arg NAME:=VALUE
    p.set_defaults(func=cmd_render)
    return p
