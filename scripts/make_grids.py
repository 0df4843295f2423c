#!/usr/bin/env python3
"""
Precompute the convex-hull data of the Hopf orientation grids.

Precompute the convex-hull data (neighbour graph, covering radius) of the Hopf
orientation grids and of their symmetry reductions, and write it to ``cage_ros/data/grids/``.

``cage_ros.engine.orientations`` looks for ``<name>.npz`` there before computing a hull (or
using the user cache).  Each file stores the point set and labels it was computed for, so
a file that does not match the current grid is ignored (never trusted).  Loading a shipped
hull needs no scipy, which is most of what a fresh ``cage-ros check`` would otherwise spend
on orientations.  Run from the package root:

    python scripts/make_grids.py            # the shipped set (several minutes)
    python scripts/make_grids.py 576 4608   # only these sizes (the shipped groups)

What is shipped, for each size (``SHIPPED``): the grid itself (objects without symmetry:
meshes) and its reductions by the box groups (cube: 24 rotations; square prism about x, y
or z: 8; a box with three different edges: 4).  The 36864 grid ships its full and
cube-reduced hulls only (the others would be ~0.8 MB each).  The axial reductions (cones,
cylinders) are small 3-D hulls and need scipy anyway (their shapes and nearest-direction
queries do); they go to the user cache only.
"""

from __future__ import annotations

from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cage_ros.engine import orientations as o  # noqa: E402, I100

OUT = ROOT / 'cage_ros' / 'data' / 'grids'
#: the finite groups of the built-in box objects
GROUPS = {
    'cube': o.cube_group(),
    'box': o.box_group((1.0, 2.0, 3.0)),
    'square_x': o.box_group((2.0, 1.0, 1.0)),
    'square_y': o.box_group((1.0, 2.0, 1.0)),
    'square_z': o.box_group((1.0, 1.0, 2.0)),
}
#: size -> the finite groups whose reductions are shipped (the unreduced grid always is)
SHIPPED = {72: tuple(GROUPS), 576: tuple(GROUPS), 4608: tuple(GROUPS), 36864: ('cube',)}


def _write(name: str, points: np.ndarray, labels: np.ndarray) -> None:
    full = np.concatenate([points, -points]) if len(labels) == 2 * len(points) else points
    t0 = time.perf_counter()
    hull = o.sphere_hull_graph(full, labels)
    dt = time.perf_counter() - t0
    path = OUT / f'{name}.npz'
    o.save_hull_entry(path, points, hull, labels)
    print(f'{path.name}: {len(points)} points, {len(hull.edges)} edges, covering '
          f'{np.degrees(hull.covering_angle):.3f} deg (sphere angle), hull {dt:.1f} s, '
          f'{path.stat().st_size / 1e3:.0f} kB', flush=True)


def main(sizes: list[int]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for n in sizes:
        g = o.OrientationGrid(*o.hopf_grid(n))  # not the cached one: no shipped file used
        idx = np.arange(n)
        _write(f'hopf_{n}', g.quaternions, np.concatenate([idx, idx]))
        for key in SHIPPED.get(n, ('cube',)):
            group = GROUPS[key]
            _, members, lab = o.finite_class_members(g.quaternions, group)
            _write(o.reduced_cache_name(n, group), members, np.concatenate([lab, lab]))


if __name__ == '__main__':
    main([int(a) for a in sys.argv[1:]] or list(SHIPPED))
