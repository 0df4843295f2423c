"""
The paper's 0.020 m cube as a box and as a 12-triangle mesh (shape_msgs/Mesh-like input).

Verdicts and times of the engine, certified and nominal, closed and open hand.

    .venv/bin/python bench/mesh_object.py [--nominal-576]

Mesh objects are not reduced by symmetry (the box's 24 rotations) and are rasterised
triangle by triangle, so the nominal test costs far more for the mesh; the certified test
proves both postures quickly.  The nominal test at 576 orientations takes minutes for the
mesh: it runs only with --nominal-576.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def main(argv=None) -> int:
    import trimesh

    from cage_ros.engine import objects
    from cage_ros.engine.query import check_cage
    from cage_ros.engine.result import GridSpec
    from cage_ros.model.hand import Hand

    argv = sys.argv[1:] if argv is None else argv
    cube = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    mesh, _ = objects.from_indexed_mesh(np.asarray(cube.vertices), np.asarray(cube.faces),
                                        'cube mesh')
    box = objects.box([0.02, 0.02, 0.02])
    paper = Hand.paper()
    runs = [('certified', 576),
            ('nominal', 72)] + ([('nominal', 576)] if '--nominal-576' in argv else [])
    print('posture  object  mode       orientations  verdict      certified  time (s)')
    for posture, joints in (('closed', None), ('open', {j: 0.0 for j in paper.joint_names})):
        hand = paper.geometry(joints)
        for obj in (box, mesh):
            for mode, n in runs:
                t0 = time.perf_counter()
                r = check_cage(hand, obj, [0.0, 0.0, 0.015], [0.0, 0.0, 0.0, 1.0], mode=mode,
                               grid=GridSpec(voxel_size=0.002, box_size=0.1, orientations=n))
                print(f'{posture:8s} {obj.kind:7s} {mode:10s} {n:12d}  {r.verdict.name:12s} '
                      f'{str(r.certified):10s} {time.perf_counter() - t0:7.2f}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
