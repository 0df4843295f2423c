"""Real hands from the example-robot-data wheel (issue 14): certified answers on 2 mm voxels and
576 orientations, each query run twice in this process ("warm" = the second run, the
evaluation cache cleared), and the peak resident memory.

    .venv/bin/python bench/real_hands.py

Allegro (boxes and spheres) with a 10 mm sphere in front of the flat hand; the Psyonic hand
of alex_description (18 798 mesh triangles; its vendor mimic names repaired) with a 5 mm
sphere beside it.  Wall-clock times on a shared machine: compare within one run.
"""

from __future__ import annotations

import importlib.metadata
import re
import resource
import time
from pathlib import Path

import numpy as np

from cage_ros.engine import objects
from cage_ros.engine.nominal import clear_cache
from cage_ros.engine.query import check_cage
from cage_ros.engine.result import GridSpec
from cage_ros.model.description import load_hand, subtree
from cage_ros.model.packages import PackageResolver


def main() -> None:
    prefix = Path(importlib.metadata.distribution("example-robot-data").locate_file("cmeel.prefix"))
    resolver = PackageResolver(ament_prefix_path=str(prefix), ros_package_path="")
    robots = resolver.find("example-robot-data") / "robots"
    grid = GridSpec(voxel_size=0.002, orientations=576, box_size=None)
    t = time.perf_counter()
    allegro = load_hand(robots / "allegro_hand_description" / "urdf" / "allegro_right_hand.urdf", packages=resolver)
    t_allegro = time.perf_counter() - t
    whole = (robots / "alex_description" / "urdf" / "alex_psyonic_hands.urdf").read_text()
    text = re.sub(r'<mimic joint\s*=\s*"(\w+)_q1"', r'<mimic joint="Right_\1_q1"',
                  subtree(whole, "RightPsyonicAbilityBaseLink", name="psyonic_right"))
    t = time.perf_counter()
    psyonic = load_hand(text, packages=resolver)
    t_psyonic = time.perf_counter() - t
    print(f"load: allegro {t_allegro:.2f} s, psyonic {t_psyonic:.2f} s "
          f"({len(psyonic.geometry().pieces)} pieces)")
    cases = [("allegro open, sphere r=10 mm", allegro, allegro.default_positions(), 0.01, [0.04, 0.0, 0.05]),
             ("psyonic open, sphere r=5 mm", psyonic, psyonic.default_positions(), 0.005, [-0.1, 0.0, 0.17])]
    print(f"{'case':32s} {'verdict':14s} {'cold s':>8s} {'warm s':>8s}")
    for label, hand, q, r, pos in cases:
        g = hand.geometry(q)
        times = []
        for _ in range(2):
            clear_cache()
            t = time.perf_counter()
            res = check_cage(g, objects.from_name("sphere", [r]), np.array(pos), np.array([0, 0, 0, 1.0]),
                             grid=grid, mode="certified")
            times.append(time.perf_counter() - t)
        cert = "certified" if res.certified else "not cert."
        print(f"{label:32s} {res.verdict.name + ' ' + cert:14s} {times[0]:8.2f} {times[1]:8.2f}")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
