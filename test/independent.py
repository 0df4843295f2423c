"""
Collision tests written independently of the engine, for checking it in tests.

* :func:`convex_overlap` — do two convex hulls (vertex sets) intersect?  A linear
  programme (scipy.optimize.linprog): find convex weights with equal combinations.
* :func:`segment_box_overlap` — Liang–Barsky clipping of a segment against a box in the
  box's own frame.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog


def convex_overlap(va: np.ndarray, vb: np.ndarray) -> bool:
    """Return True when conv(va) and conv(vb) share a point (touching counts)."""
    va, vb = np.asarray(va, float), np.asarray(vb, float)
    na, nb = len(va), len(vb)
    # variables: lambda (na), mu (nb) >= 0; sum lambda = 1, sum mu = 1; va^T l - vb^T m = 0
    a_eq = np.zeros((5, na + nb))
    a_eq[0:3, :na] = va.T
    a_eq[0:3, na:] = -vb.T
    a_eq[3, :na] = 1
    a_eq[4, na:] = 1
    b_eq = np.array([0, 0, 0, 1, 1], float)
    res = linprog(np.zeros(na + nb), A_eq=a_eq, b_eq=b_eq, bounds=(0, None), method='highs')
    return res.status == 0


def segment_box_overlap(a, b, half_extents, position, rotation) -> bool:
    """
    Tell whether segment [a, b] (world) meets the box of ``half_extents`` at a pose.

    Does segment [a, b] (world) meet the box of ``half_extents`` at ``position``/``rotation``?
    """
    r = np.asarray(rotation, float)
    p0 = (np.asarray(a, float) - position) @ r
    d = (np.asarray(b, float) - np.asarray(a, float)) @ r
    t0, t1 = 0.0, 1.0
    for k in range(3):
        h = half_extents[k]
        if abs(d[k]) < 1e-15:
            if p0[k] < -h or p0[k] > h:
                return False
            continue
        ta, tb = (-h - p0[k]) / d[k], (h - p0[k]) / d[k]
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return False
    return True
