"""
Near-threshold cubes in the paper hand: certified verdict and time per scene (issue 12, item 5).

The paper hand's widest gap, between two neighbouring vertical second links, is GAP = 2·(14 +
12·cos 50°)·sin 22.5° mm ≈ 16.62 mm: a cube with a larger edge is caged (each of its widths is at
least its edge), a smaller one slips through face-on.

    .venv/bin/python bench/proofs.py            # cubes GAP ± 0.3 / 0.5 mm, 1 mm, 4608
    .venv/bin/python bench/proofs.py --budget 20

"warm" is the second run of the same query with the evaluation cache cleared (grids loaded,
workers started), as in bench/run.py.  Times are wall-clock on this machine; compare within
one run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

LINK2_RADIUS = 0.014 + 0.012 * math.cos(math.radians(50))
GAP = 2 * LINK2_RADIUS * math.sin(math.pi / 8)


def scenes():
    """(name, edge m, truth) with the truth from the geometry above."""
    out = []
    for d in (+0.0005, +0.0003, -0.0003, -0.0005):
        edge = GAP + d
        out.append((f'cube {edge * 1000:.2f} mm (GAP {d * 1000:+.1f})', edge,
                    'CAGED' if d > 0 else 'ESCAPES'))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--budget', type=float, default=20.0, help='time_budget per query (s)')
    ap.add_argument('--orientations', type=int, default=4608)
    ap.add_argument('--voxel', type=float, default=0.001)
    a = ap.parse_args(argv)

    from cage_ros.engine import objects, parallel
    from cage_ros.engine.nominal import clear_cache
    from cage_ros.engine.query import check_cage
    from cage_ros.engine.result import GridSpec
    from cage_ros.model.hand import Hand

    hand = Hand.paper().geometry()
    spec = GridSpec(voxel_size=a.voxel, orientations=a.orientations)
    start, ident = [0.0, 0.0, 0.015], [0.0, 0.0, 0.0, 1.0]
    print(f'near-threshold cubes, paper hand, {a.voxel:g} m voxels, {a.orientations} '
          'orientations, '
          f'certified, budget {a.budget:g} s, {os.cpu_count()} CPUs')
    rows = []
    for name, edge, truth in scenes():
        obj = objects.box([edge] * 3)
        check_cage(hand, obj, start, ident, grid=spec, mode='certified', time_budget=a.budget)
        clear_cache()
        t = time.perf_counter()
        r = check_cage(hand, obj, start, ident, grid=spec, mode='certified', time_budget=a.budget)
        warm = time.perf_counter() - t
        verdict = r.verdict.name + ('' if r.certified else ' (not certified)')
        how = r.detail.split(' (tried:')[0][:70]
        rows.append([name, truth, verdict, f'{warm:.2f}', how])
    widths = [max(len(str(x[i])) for x in rows + [['scene', 'truth', 'verdict', 'warm s', 'how']])
              for i in range(5)]
    for row in [['scene', 'truth', 'verdict', 'warm s', 'how'], ['-' * w for w in widths]] + rows:
        print('  '.join(str(c).ljust(w) for c, w in zip(row, widths)))
    parallel.shutdown(wait=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
