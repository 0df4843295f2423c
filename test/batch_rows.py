"""
Query tables for the batch tests: paper-hand postures from open to closed, several objects.

The scales avoid the few postures near each object's caging threshold (those take the whole
time budget and may end UNCERTAIN or not depending on the machine's load), so every row's
answer is decided well inside the budget and two runs must agree row by row.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

JOINTS = [f'finger{f}_joint{j}' for f in range(8) for j in range(1, 5)]
# 50/40/40/40 deg
PAPER = np.array([0.8727 if j == 1 else 0.6981 for f in range(8) for j in range(1, 5)])
GRID = {'voxel_size': 0.002, 'box_size': 0.1, 'orientations': 576}

#: object -> the posture scales (of the paper's posture) screened for it
OBJECTS = {
    'box20': ({'type': 'box', 'dimensions': [0.02, 0.02, 0.02]},
              list(np.linspace(0.0, 0.7, 20)) + list(np.linspace(0.95, 1.15, 30))),
    'box15': ({'type': 'box', 'dimensions': [0.015, 0.015, 0.015]},
              list(np.linspace(0.0, 0.85, 50))),
    'sphere': ({'type': 'sphere', 'dimensions': [0.009]}, list(np.linspace(0.0, 0.3, 50))),
    'cylinder': ({'type': 'cylinder', 'dimensions': [0.02, 0.008]},
                 list(np.linspace(0.0, 0.9, 50))),
}

#: the columns two runs must agree on (compute_time and detail may differ: detail can name a
#: step that ran out of time on a loaded machine before a later one decided)
COMPARED = ('id', 'row', 'verdict', 'certified', 'free_components', 'caged_volume',
            'orientations_evaluated', 'escape_path_poses', 'escape_path_length')


def posture(scale: float) -> dict[str, float]:
    return {name: float(round(scale * q, 6)) for name, q in zip(JOINTS, PAPER)}


def write_scene(folder: Path, obj: dict | None = None, grid: dict | None = None) -> Path:
    path = folder / 'base.yaml'
    obj = obj or OBJECTS['box20'][0]
    grid = grid or GRID
    path.write_text(f'hand: paper\nobject: {json.dumps(obj)}\npose: {{position: [0.0, 0.0, '
                    f'0.015]}}\n'
                    f'grid: {json.dumps(grid)}\nmode: certified\n')
    return path


def write_jsonl(path: Path, objects=OBJECTS) -> int:
    """One full scene per line, object after object; returns the number of rows."""
    n = 0
    with open(path, 'w') as fh:
        for name, (obj, scales) in objects.items():
            for k, s in enumerate(scales):
                fh.write(json.dumps({'id': f'{name}-{k}', 'hand': 'paper', 'joints': posture(s),
                                     'object': obj,
                                     'pose': {'position': [0.0, 0.0, 0.015]}, 'grid': GRID,
                                     'mode': 'certified'}) + '\n')
                n += 1
    return n


def table_rows(table) -> list[tuple]:
    """Return the compared columns of an output table, row by row, ordered by input row."""
    cols = {c: table.column(c).to_pylist() for c in COMPARED}
    rows = [tuple(cols[c][i] for c in COMPARED) for i in range(table.num_rows)]
    return sorted(rows, key=lambda r: r[1])
