"""
Real hands from the example-robot-data wheel (issue 14).

Certified answers on 2 mm voxels and 576 orientations, each query run twice in this process ("warm"
= the second run, the evaluation cache cleared), the peak resident memory, and the memory of each
mode against its budget.

    .venv/bin/python bench/real_hands.py [--skip WORD ...]

Hands:

* Allegro (its URDF's collision boxes and fingertip spheres), open (the defaults) and closed
  (fingers flexed 1.3 rad at each joint, the thumb opposed) around a 12 mm sphere;
* the Psyonic hand of alex_description (18 798 OBJ mesh triangles; its vendor mimic names
  repaired) with a 5 mm sphere beside it;
* "Allegro meshes": the Allegro URDF with each link's *visual* STL meshes as its collision
  geometry (27 258 triangles: a hand with >= 20 000 collision triangles);
* a ring: one closed, non-convex mesh of 24 000 triangles (a torus), with a sphere and a
  cube inside its tube (CAGED) — the hardest case here for the ball and nominal tests.

Memory: each query in a child process with one worker (the evaluation runs in it) and
``memory_budget`` set to the query's own estimate; "grew" is the child's peak RSS minus its
RSS just before the query (the interpreter and the hand are not the query's).

``--skip WORD`` leaves out the cases whose label contains WORD (e.g. to run this file with an
older engine, whose 1 mm sphere used 9 GiB).  Wall-clock times on a shared machine: compare
within one run.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
from pathlib import Path
import re
import resource
import subprocess
import sys
import tempfile
import time

from cage_ros.engine import objects
from cage_ros.engine.nominal import clear_cache
from cage_ros.engine.query import check_cage
from cage_ros.engine.result import GridSpec
from cage_ros.model.description import load_hand, subtree
from cage_ros.model.hand import Hand, HandError
from cage_ros.model.packages import PackageResolver
import numpy as np

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def visual_as_collision(text: str) -> str:
    """Each link's <collision> elements replaced by copies of its <visual> ones."""
    def link(m):
        body = re.sub(r'<collision>.*?</collision>', '', m.group(0), flags=re.S)
        vis = re.findall(r'<visual>(.*?)</visual>', body, flags=re.S)
        vis = [re.sub(r'<material[^>]*/>|<material[^>]*>.*?</material>', '', v,
                      flags=re.S) for v in vis]
        return body.replace('</link>',
                            ''.join(f'<collision>{v}</collision>' for v in vis) + '</link>')
    return re.sub(r'<link\b[^>]*>.*?</link>', link, text, flags=re.S)


def ring_urdf(folder: Path) -> Path:
    import trimesh

    ring = trimesh.creation.torus(major_radius=0.04, minor_radius=0.012, major_sections=200,
                                  minor_sections=60)
    ring.export(folder / 'ring.stl')
    path = folder / 'ring.urdf'
    path.write_text('<robot name="ring"><link name="base"><collision><geometry><mesh '
                    'filename="ring.stl"/>'
                    '</geometry></collision></link></robot>')
    return path


def closed_allegro(hand):
    flex, thumb = (0.0, 1.3, 1.3, 1.3), (1.396, 0.8, 0.6, 0.6)
    q = {f'joint_{4 * f + j}.0': flex[j] for f in range(3) for j in range(4)}
    q.update({f'joint_{12 + j}.0': thumb[j] for j in range(4)})
    return q


_CHILD = r"""
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import real_hands as rh
from cage_ros.engine import objects
from cage_ros.engine.query import check_cage, plan_query
from cage_ros.engine.result import GridSpec

def status(key):  # VmRSS now, VmHWM its peak (ru_maxrss would carry the parent's over exec)
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key))

if __name__ == "__main__":
    name, voxel, mode, n = sys.argv[2], float(sys.argv[3]), sys.argv[4], int(sys.argv[5])
    hand = rh.allegro_hand()
    g = hand.geometry(hand.default_positions())
    obj = objects.from_name(name, [0.01] if name == "sphere" else [0.02, 0.02, 0.02])
    x, grid = np.array([0.04, 0.0, 0.05]), GridSpec(voxel_size=voxel, orientations=n, box_size=None)
    budget = plan_query(g, obj, x, grid).memory
    before = status("VmRSS")
    res = check_cage(g, obj, x, np.array([0, 0, 0, 1.0]), grid=grid, mode=mode, memory_budget=budget)
    peak = status("VmHWM")
    print(json.dumps({"budget": budget, "before": before, "peak": peak, "verdict": res.verdict.name}))
"""  # noqa: E501 - the child's code, as it runs


def resolver():
    prefix = Path(
        importlib.metadata.distribution('example-robot-data').locate_file('cmeel.prefix')
    )
    return PackageResolver(ament_prefix_path=str(prefix), ros_package_path='')


def robots() -> Path:
    return resolver().find('example-robot-data') / 'robots'


def allegro_hand():
    return load_hand(robots() / 'allegro_hand_description' / 'urdf' / 'allegro_right_hand.urdf',
                     packages=resolver())


def memory_case(name: str, voxel: float, mode: str, n: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        script = Path(d) / 'child.py'
        script.write_text(_CHILD)
        env = dict(os.environ, CAGE_ROS_WORKERS='1')
        out = subprocess.run([sys.executable, str(script), str(Path(__file__).parent), name,
                              str(voxel), mode,
                              str(n)], capture_output=True, text=True, env=env, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-1500:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--skip', action='append', default=[],
                    help='leave out cases whose label has this word')
    args = ap.parse_args()

    def wanted(label):
        return not any(w in label for w in args.skip)

    res_ = resolver()
    grid = GridSpec(voxel_size=0.002, orientations=576, box_size=None)
    t = time.perf_counter()
    allegro = allegro_hand()
    t_allegro = time.perf_counter() - t
    whole = (robots() / 'alex_description' / 'urdf' / 'alex_psyonic_hands.urdf').read_text()
    text = re.sub(r'<mimic joint\s*=\s*"(\w+)_q1"', r'<mimic joint="Right_\1_q1"',
                  subtree(whole, 'RightPsyonicAbilityBaseLink', name='psyonic_right'))
    t = time.perf_counter()
    psyonic = load_hand(text, packages=res_)
    t_psyonic = time.perf_counter() - t
    t = time.perf_counter()
    meshes = load_hand(visual_as_collision(
        (robots() / 'allegro_hand_description' / 'urdf' / 'allegro_right_hand.urdf').read_text()),
                       packages=res_)
    t_meshes = time.perf_counter() - t
    tmp = tempfile.TemporaryDirectory()
    t = time.perf_counter()
    try:
        ring = Hand.from_urdf(ring_urdf(Path(tmp.name)))
        ring_note = f'ring {time.perf_counter() - t:.2f} s ({len(ring.geometry().pieces)} pieces)'
    except HandError as e:  # an engine with a per-file triangle limit
        ring, ring_note = None, f'ring refused: {e}'
    print(f'load: allegro {t_allegro:.2f} s, psyonic {t_psyonic:.2f} s '
          f'({len(psyonic.geometry().pieces)} pieces), allegro meshes {t_meshes:.2f} s '
          f'({len(meshes.geometry().pieces)} pieces), {ring_note}')
    sphere = lambda r: objects.from_name('sphere', [r])  # noqa: E731
    cube = lambda a: objects.from_name('box', [a, a, a])  # noqa: E731
    cases = [
        ('allegro open, sphere r=10 mm', allegro, allegro.default_positions(), sphere(0.01),
         [0.04, 0.0, 0.05]),
        ('allegro open, cube 20 mm', allegro, allegro.default_positions(), cube(0.02),
         [0.04, 0.0, 0.05]),
        ('allegro closed, sphere r=12 mm', allegro, closed_allegro(allegro), sphere(0.012),
         [0.034, -0.021, -0.039]),
        ('allegro closed, cube 16 mm', allegro, closed_allegro(allegro), cube(0.016),
         [0.034, -0.021, -0.039]),
        ('psyonic open, sphere r=5 mm', psyonic, psyonic.default_positions(), sphere(0.005),
         [-0.1, 0.0, 0.17]),
        ('allegro meshes open, sphere r=10 mm', meshes, meshes.default_positions(), sphere(0.01),
         [0.04, 0.0, 0.05]),
        ('allegro meshes open, cube 20 mm', meshes, meshes.default_positions(), cube(0.02),
         [0.04, 0.0, 0.05]),
        ('ring, sphere r=4 mm in the tube', ring, {}, sphere(0.004), [0.04, 0.0, 0.0]),
        ('ring, cube 6 mm in the tube', ring, {}, cube(0.006), [0.04, 0.0, 0.0]),
    ]
    print(f"{'case (certified, 2 mm, 576 orientations)':42s} {'verdict':20s} {'cold s':>8s} "
          f"{'warm s':>8s}")
    for label, hand, q, obj, pos in cases:
        if not wanted(label) or hand is None:
            continue
        g = hand.geometry(q)
        times = []
        for _ in range(2):
            clear_cache()
            t = time.perf_counter()
            res = check_cage(g, obj, np.array(pos), IDENTITY, grid=grid, mode='certified')
            times.append(time.perf_counter() - t)
        cert = 'certified' if res.certified else 'not cert.'
        print(f"{label:42s} {res.verdict.name + ' ' + cert:20s} {times[0]:8.2f} {times[1]:8.2f}",
              flush=True)
    print('peak RSS of this process: '
          f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB')

    print(f"\n{'memory (allegro open, one worker)':42s} {'budget MiB':>10s} {'grew MiB':>9s} "
          f"{'ratio':>6s} "
          f"{'peak MiB':>9s}")
    for name, voxel, mode, n in [('sphere', 0.002, 'nominal', 576), ('sphere', 0.001, 'nominal',
                                                                     576),
                                 ('sphere', 0.001, 'certified',
                                  576), ('box', 0.002, 'nominal', 576),
                                 ('box', 0.001, 'nominal', 72), ('box', 0.002, 'certified', 576)]:
        label = f'{name} {voxel * 1000:g} mm {mode} {n}'
        if not wanted(label):
            continue
        m = memory_case(name, voxel, mode, n)
        grew = m['peak'] - m['before']
        print(f"{label:42s} {m['budget'] / 2**20:10.1f} {grew / 2**20:9.1f} "
              f"{grew / m['budget']:6.2f} "
              f"{m['peak'] / 2**20:9.1f}", flush=True)


if __name__ == '__main__':
    main()
