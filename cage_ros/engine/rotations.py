"""
Quaternions and rotations: the one module of them (everything in ``(x, y, z, w)`` order).

Conventions: unit quaternions in ROS order ``(x, y, z, w)``, float64, Hamilton product;
``q`` and ``-q`` are the same rotation.  Functions over ``(..., 4)`` arrays broadcast.
The rotation angle between two orientations is the angle of ``q1⁻¹·q2`` in ``[0, π]``
(:func:`rotation_angle`); scalar copies on hot paths (``sampling._angle``, the C kernel's
slerp) compute the same formula and say so.
"""

from __future__ import annotations

import math
from typing import Union

import numpy as np

try:  # built by `pip install -e .` / colcon from _kernels.c; the numpy code is the fallback
    from . import _kernels as _compiled
except ImportError:  # pragma: no cover - a build without a C compiler
    _compiled = None

__all__ = ['TIE_TOL', 'quat_multiply', 'quat_conjugate', 'quat_to_matrix', 'matrix_to_quat',
           'canonical_sign', 'axis_angle_quat', 'rotate_z_axis', 'random_quaternions',
           'rotation_angle', 'slerp', 'slerp_many']

#: Tolerance used when ranking candidates (ties within it are broken by the next key).
TIE_TOL = 1e-9


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a·b`` of quaternions ``(..., 4)`` in (x, y, z, w) order (broadcasts)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions) of ``(..., 4)`` quaternions."""
    q = np.array(q, dtype=float)
    q[..., :3] *= -1.0
    return q


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """
    Return unit quaternions of rotation matrices.

    Unit quaternions ``(..., 4)`` (x, y, z, w, canonical sign) of rotation matrices
    ``(..., 3, 3)``.  Shepperd's method: use the largest of the four squared components, so the
    result is accurate for every rotation.
    """
    m = np.asarray(m, dtype=float)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # 4·c² for c = w, x, y, z
    sq = np.stack([1 + tr,
                   1 + 2 * m[:, 0, 0] - tr,
                   1 + 2 * m[:, 1, 1] - tr,
                   1 + 2 * m[:, 2, 2] - tr], axis=1)
    k = np.argmax(sq, axis=1)
    s = 2.0 * np.sqrt(np.maximum(sq[np.arange(len(m)), k], 1e-300))  # = 4·|c_k|
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    q = np.empty((len(m), 4))
    cases = [  # (x, y, z, w) * s for k = w, x, y, z
        np.stack([d21, d02, d10, s * s / 4], 1),
        np.stack([s * s / 4, s01, s02, d21], 1),
        np.stack([s01, s * s / 4, s12, d02], 1),
        np.stack([s02, s12, s * s / 4, d10], 1),
    ]
    for idx, case in enumerate(cases):
        sel = k == idx
        q[sel] = case[sel] / s[sel, None]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return canonical_sign(q).reshape(shape + (4,))


def canonical_sign(q: np.ndarray, tol: float = TIE_TOL) -> np.ndarray:
    """
    ``±q`` with the canonical sign.

    ``w > 0``; if ``|w| <= tol`` the first of x, y, z with ``|c| > tol`` is positive. Works on
    ``(..., 4)``; returns a new array.
    """
    q = np.array(q, dtype=float)
    comps = q[..., [3, 0, 1, 2]]
    big = np.abs(comps) > tol
    first = np.argmax(big, axis=-1)
    lead = np.take_along_axis(comps, first[..., None], axis=-1)[..., 0]
    q[lead < 0] *= -1.0
    return q


def axis_angle_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """
    Quaternions ``(..., 4)`` of rotations by ``angle`` (rad) about unit ``axis``.

    (broadcasts).
    """
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def rotvec_quat(v: np.ndarray) -> np.ndarray:
    """
    Quaternions ``(..., 4)`` of rotation vectors ``v`` (..., 3) (axis × angle, rad).

    The identity where ``|v|`` is below 1e-12.
    """
    v = np.asarray(v, dtype=float)
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    q = np.concatenate([v / np.maximum(a, 1e-12) * np.sin(a / 2), np.cos(a / 2)], axis=-1)
    return np.where(a < 1e-12, np.array([0.0, 0.0, 0.0, 1.0]), q)


def rotate_z_axis(q: np.ndarray) -> np.ndarray:
    """``R(q) @ [0, 0, 1]`` for quaternions ``(..., 4)``: where the object's z axis points."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


def random_quaternions(n: int, rng: Union[np.random.Generator, int, None] = None) -> np.ndarray:
    """``n`` orientations drawn uniformly (Haar measure) from SO(3), canonical sign."""
    rng = np.random.default_rng(rng)
    q = rng.normal(size=(n, 4))
    return canonical_sign(q / np.linalg.norm(q, axis=1, keepdims=True))


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) — or (N, 3, 3) — of unit quaternion(s) in (x, y, z, w) order."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q, -1, 0)
    m = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def rotation_angle(q1, q2):
    """
    Return the rotation angle between quaternions, accurate at every angle.

    Rotation angle (rad, in ``[0, π]``) of ``q1⁻¹·q2`` for quaternions ``(..., 4)``
    (broadcasts; normalised first): ``2·atan2(|v|, |w|)`` of ``(v, w) = q1⁻¹·q2``, accurate
    for small angles and near π alike (``2·acos|q1·q2|`` is not near 0).  A float64 scalar
    for two single quaternions, else an array.
    """
    a = np.asarray(q1, dtype=float)
    b = np.asarray(q2, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    rel = quat_multiply(quat_conjugate(a), b)
    out = 2.0 * np.arctan2(np.linalg.norm(rel[..., :3], axis=-1), np.abs(rel[..., 3]))
    return out[()]


def slerp(qa, qb, t: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions (shortest arc), ``t`` in [0, 1]."""
    qa, qb = np.asarray(qa, float), np.asarray(qb, float)
    if float(qa @ qb) < 0:
        qb = -qb
    rel = quat_multiply(quat_conjugate(qa), qb)
    vec = rel[:3]
    s = float(np.linalg.norm(vec))
    if s < 1e-300:
        return qa.copy()
    half = math.atan2(s, float(rel[3]))
    step = np.concatenate([vec / s * math.sin(t * half), [math.cos(t * half)]])
    out = quat_multiply(qa, step)
    return out / np.linalg.norm(out)


def slerp_many(qa: np.ndarray, qb: np.ndarray, t: np.ndarray) -> np.ndarray:
    """
    ``slerp(qa, qb, t_i)`` for each ``t_i`` (the shortest arc), as :func:`slerp`.

    (in C when the kernel is built).
    """
    qa, qb = np.ascontiguousarray(qa, float), np.ascontiguousarray(qb, float)
    t = np.ascontiguousarray(t, dtype=float).reshape(-1)
    if _compiled is not None:
        out = np.empty((len(t), 4))
        _compiled.slerps(qa, qb, t, out)
        return out
    if float(qa @ qb) < 0:
        qb = -qb
    conj = qa * np.array([-1.0, -1.0, -1.0, 1.0])
    rel = quat_multiply(conj, qb)
    s = float(np.linalg.norm(rel[:3]))
    t = np.asarray(t, dtype=float)
    if s < 1e-300:
        return np.broadcast_to(qa, (len(t), 4)).copy()
    half = math.atan2(s, float(rel[3]))
    steps = np.concatenate([np.outer(np.sin(t * half), rel[:3] / s), np.cos(t * half)[:, None]],
                           axis=1)
    out = quat_multiply(qa[None], steps)
    return out / np.linalg.norm(out, axis=1, keepdims=True)
