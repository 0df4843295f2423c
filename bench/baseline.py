"""
A straightforward implementation of the paper's method, for comparison only.

What the paper describes, done directly: the hand as representative points (its joints,
points along each limb at voxel spacing, and points over the palm plate), each rounded to
its voxel as in the paper's Figure 1b; for every orientation of the grid (no symmetry
reduction) and every voxel of the full 100³ grid (no region of interest), a voxel is
blocked when a robot point lies inside the object placed at the voxel's centre — computed
as the convolution (FFT) of the point grid with the rotated object's voxel stamp; free
voxels are labelled with ``scipy.ndimage.label`` (26-connected);
the label grids of all orientations are kept, and components of neighbouring orientations
that share a voxel are merged with union-find.

It uses the engine only for the hand's geometry and the orientation grid (the inputs),
never for the computation being compared.  Boxes only.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import ndimage, signal


def robot_points(hand_geometry, spacing: float) -> np.ndarray:
    """
    Return representative points of the hand.

    Limb segments sampled every ``spacing`` m (joints included), the palm plate sampled on its
    mid-plane at ``spacing`` (thinner than any object here).
    """
    pts = []
    for piece in hand_geometry.pieces:
        v = piece.vertices
        if piece.is_segment:
            n = max(2, int(np.ceil(np.linalg.norm(v[1] - v[0]) / spacing)) + 1)
            t = np.linspace(0.0, 1.0, n)[:, None]
            pts.append(v[0] + t * (v[1] - v[0]))
        else:
            lo, hi = v.min(axis=0), v.max(axis=0)
            mid = (lo[2] + hi[2]) / 2
            axes = [np.arange(lo[k], hi[k] + spacing / 2, spacing) for k in range(2)]
            xy = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 2)
            cand = np.column_stack([xy, np.full(len(xy), mid)])
            inside = np.all(
                cand @ piece.face_normals.T <= piece.support(piece.face_normals) + 1e-12, axis=1
            )
            pts.append(np.concatenate([cand[inside], v]))
    return np.concatenate(pts)


class _UnionFind:

    def __init__(self):
        self.parent = {}

    def find(self, a):
        self.parent.setdefault(a, a)
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def union(self, a, b):
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[rb] = ra


def baseline_check(hand_geometry, half_extents, position, orientation, quaternions, edges,
                   voxel_size=0.001, box_size=0.1):
    """
    Run the paper's method plainly.

    Returns ``(verdict, seconds)`` ('CAGED' | 'ESCAPES' | 'UNCERTAIN' when the start voxel is
    blocked).
    """
    from cage_ros.engine.rotations import quat_to_matrix

    t0 = time.perf_counter()
    half = np.asarray(half_extents, dtype=float)
    lo, hi = hand_geometry.bounds()
    n = int(round(box_size / voxel_size))
    origin = (lo + hi) / 2 - n * voxel_size / 2
    points = robot_points(hand_geometry, voxel_size)
    occupied = np.zeros((n, n, n), dtype=np.float32)
    idx = np.floor((points - origin) / voxel_size).astype(int)
    idx = idx[np.all((idx >= 0) & (idx < n), axis=1)]
    occupied[tuple(idx.T)] = 1.0
    reach = float(np.linalg.norm(half))
    m = int(np.ceil(reach / voxel_size))
    offsets = np.arange(-m, m + 1) * voxel_size
    off = np.stack(np.meshgrid(offsets, offsets, offsets, indexing='ij'), axis=-1)
    labels = np.zeros((len(quaternions), n, n, n), dtype=np.uint16)
    boundary_labels = []
    for i, q in enumerate(quaternions):
        r = quat_to_matrix(q)
        # voxel x is blocked when a point p has x - p in -R·O, i.e. |R^T (p - x)| <= half
        stamp = np.all(np.abs((-off) @ r) <= half, axis=-1).astype(np.float32)
        blocked = signal.fftconvolve(occupied, stamp, mode='same') > 0.5
        lab, _ = ndimage.label(~blocked, structure=np.ones((3, 3, 3)))
        labels[i] = lab
        faces = np.concatenate([lab[0].ravel(), lab[-1].ravel(), lab[:, 0].ravel(),
                                lab[:, -1].ravel(),
                                lab[:, :, 0].ravel(), lab[:, :, -1].ravel()])
        boundary_labels.append(set(np.unique(faces[faces > 0]).tolist()))
    uf = _UnionFind()
    for i in range(len(quaternions)):
        for b in boundary_labels[i]:
            uf.union(('inf',), (i, b))
    for i, j in edges:
        both = (labels[i] > 0) & (labels[j] > 0)
        keys = np.unique(labels[i][both].astype(np.int64) * 65536 + labels[j][both])
        for key in keys:
            uf.union((int(i), int(key) // 65536), (int(j), int(key) % 65536))
    start_orientation = int(
        np.argmax(np.abs(np.asarray(quaternions) @ np.asarray(orientation, float)))
    )
    idx = tuple(int(np.floor((position[k] - origin[k]) / voxel_size)) for k in range(3))
    start_label = int(labels[start_orientation][idx])
    if start_label == 0:
        return 'UNCERTAIN', time.perf_counter() - t0
    caged = uf.find((start_orientation, start_label)) != uf.find(('inf',))
    return ('CAGED' if caged else 'ESCAPES'), time.perf_counter() - t0
