"""
The window-layer CAGED proof (``cage_ros.engine.layer_proof``, issue 12 item 4) alone, per scene.

The layer, the cells tested and left unproven per level of refinement, the time.

    .venv/bin/python bench/window_layer_proof.py     # the orientation-caged bricks
    .venv/bin/python bench/window_layer_proof.py --scene cube-4,brick-1 --threads 1

The argument is in the engine module's docstring.  The ball test's grid is the one certified
mode uses for it (voxels of half the query's 1 mm).  Scenes known to escape must end "not
proved" (a proof there would be a false certificate).  History: the numpy prototype of this
proof (this file's first version) took 947 s on brick-oc-1; compiled, depth-first, with the
voxel split and two threads it takes about a second.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scene', default='brick-oc-1,brick-oc-2,brick-oc-3',
                    help='comma-separated box scenes of bench/general_family.py')
    ap.add_argument('--voxel', type=float, default=0.0005, help="the ball grid's voxel (m)")
    ap.add_argument('--threads', type=int, default=None, help="default: the engine's worker count")
    ap.add_argument('--budget', type=float, default=60.0, help='seconds per scene')
    args = ap.parse_args(argv)
    from cage_ros.engine.certify import ball_blocked, ball_grid
    from cage_ros.engine.layer_proof import layer_proof
    import general_family as gf

    scenes = gf.by_id()
    wrong = 0
    for sid in args.scene.split(','):
        s = scenes[sid]
        hand, obj, x0 = s.hand_geometry(), s.object(), np.array(s.position)
        t0 = time.perf_counter()
        grid = ball_grid(hand, x0, args.voxel)
        blocked = ball_blocked(hand, obj.inradius, grid)
        t1 = time.perf_counter()
        out = layer_proof(hand, obj, x0, grid, blocked, t1 + args.budget, threads=args.threads)
        t2 = time.perf_counter()
        print(f'{sid} ({s.describe_object()}, expected {s.expected}): '
              f"{'CAGED' if out.proved else 'not proved'} in {t2 - t1:.2f} s (ball grid "
              f'{t1 - t0:.2f} s)')
        print(f'  {out.note}')
        if out.counts is not None:
            levels = [f'{int(a)}/{int(b)}' for a, b in out.counts if a]
            print(f"  cells tested/unproven per level: {', '.join(levels)}")
        wrong += int(out.proved and s.expected == 'escapes')
    if wrong:
        print(f'FALSE CERTIFICATES: {wrong}')
    return 1 if wrong else 0


if __name__ == '__main__':
    sys.exit(main())
