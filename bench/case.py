"""One benchmark case in its own process; prints one JSON line (see bench/run.py)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import resource
import sys
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--cube', type=float, required=True)
    ap.add_argument('--orientations', type=int, required=True)
    ap.add_argument('--mode', choices=('certified', 'nominal', 'baseline'), required=True)
    ap.add_argument('--voxel', type=float, default=0.001)
    a = ap.parse_args()

    from cage_ros.engine import objects, orientations, parallel
    from cage_ros.engine.nominal import clear_cache
    from cage_ros.engine.query import check_cage, make_voxel_grid, region_of_interest
    from cage_ros.engine.result import GridSpec
    from cage_ros.model.hand import Hand

    hand = Hand.paper().geometry()
    obj = objects.box([a.cube] * 3)
    start, ident = [0.0, 0.0, 0.015], [0.0, 0.0, 0.0, 1.0]
    out = {}
    if a.mode == 'baseline':
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from baseline import baseline_check

        g = orientations.grid(a.orientations)
        verdict, seconds = baseline_check(hand, [a.cube / 2] * 3, start, ident, g.quaternions,
                                          g.edges,
                                          voxel_size=a.voxel)
        out.update(verdict=verdict, certified=False, warm_s=seconds, cold_s=seconds,
                   evaluated=a.orientations)
    else:
        spec = GridSpec(voxel_size=a.voxel, orientations=a.orientations)
        t = time.perf_counter()
        r = check_cage(hand, obj, start, ident, grid=spec, mode=a.mode, time_budget=600.0)
        cold = time.perf_counter() - t
        clear_cache()  # warm: grids loaded and workers started, but the C-obstacle recomputed
        t = time.perf_counter()
        r = check_cage(hand, obj, start, ident, grid=spec, mode=a.mode, time_budget=600.0)
        warm = time.perf_counter() - t
        roi = region_of_interest(hand, obj, make_voxel_grid(hand, obj, spec), start)
        out.update(verdict=r.verdict.name, certified=r.certified, warm_s=warm, cold_s=cold,
                   evaluated=r.orientations_evaluated, voxels=roi.size, detail=r.detail)
    out['rss_workers'] = parallel.worker_peak_rss()
    parallel.shutdown(wait=True)
    out['rss_main'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps(out))


if __name__ == '__main__':
    main()
