#!/usr/bin/env python3
"""Precompute the convex-hull data (neighbour graph, covering radius) of the large Hopf
orientation grids and write it to ``cage_ros/data/grids/``.

``cage_ros.orientations`` looks for ``<name>.npz`` there before computing a hull (or
using the user cache).  Each file stores the point set it was computed for, so a file that
does not match the current grid is ignored (never trusted).  Run from the package root:

    python scripts/make_grids.py            # 36864 full + cube-reduced (≈ 20 s)
    python scripts/make_grids.py 4608 36864 # choose sizes
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cage_ros import orientations as o  # noqa: E402

OUT = ROOT / "cage_ros" / "data" / "grids"
GROUPS = {"cube": o.cube_group()}


def _write(name: str, points: np.ndarray, labels: np.ndarray) -> None:
    full = np.concatenate([points, -points])
    t0 = time.perf_counter()
    hull = o.sphere_hull_graph(full, labels)
    dt = time.perf_counter() - t0
    path = OUT / f"{name}.npz"
    o.save_hull_entry(path, points, hull)
    print(f"{path.name}: {len(points)} samples, {len(hull.edges)} edges, covering "
          f"{np.degrees(2 * hull.covering_angle):.3f} deg, hull {dt:.1f} s, "
          f"{path.stat().st_size / 1e6:.2f} MB")


def main(sizes: list[int]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for n in sizes:
        g = o.OrientationGrid(*o.hopf_grid(n))  # not the cached one: no shipped file used
        idx = np.arange(n)
        _write(f"hopf_{n}", g.quaternions, np.concatenate([idx, idx]))
        for group in GROUPS.values():
            _, members, lab = o.finite_class_members(g.quaternions, group)
            _write(o.reduced_cache_name(n, group), members, np.concatenate([lab, lab]))


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [36864])
