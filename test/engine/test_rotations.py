"""
cage_ros.engine.rotations, the one module of quaternions and rotations.

The two rotation-angle formulas the engine had (``2·atan2(|v|, |w|)`` of ``q1⁻¹·q2`` in
escape.py, ``4·atan2(|a − b|, |a + b|)`` in orientations.py) agree, and both with the
matrix angle; the kept one is accurate near 0 and near π, and the scalar copy on the
sampling hot path computes the same.
"""

from __future__ import annotations

import math

from cage_ros.engine import rotations as r
from cage_ros.engine.sampling import _angle
import numpy as np
import pytest
from scipy.spatial.transform import Rotation


def _four_atan2(a, b):
    """Return the formula orientations.rotation_angle used (kept here as an oracle)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    b = b * np.where(np.sum(a * b, axis=-1) < 0, -1.0, 1.0)[..., None]
    return 4.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def _pairs(n=2000, seed=5):
    rng = np.random.default_rng(seed)
    a = r.random_quaternions(n, rng)
    # relative rotations of every size: tiny, moderate and close to π, both signs of b
    angles = np.concatenate([10.0 ** rng.uniform(-12, -3, n // 4), rng.uniform(0, math.pi, n // 2),
                             math.pi - 10.0 ** rng.uniform(-9, -2, n - n // 4 - n // 2)])
    axis = rng.normal(size=(n, 3))
    rel = r.axis_angle_quat(axis, angles)
    b = r.quat_multiply(a, rel) * rng.choice([-1.0, 1.0], size=(n, 1))
    return a, b, angles


def test_the_two_old_formulas_and_the_kept_one_agree():
    a, b, angles = _pairs()
    kept = r.rotation_angle(a, b)
    assert np.allclose(kept, angles, rtol=1e-9, atol=1e-15)
    assert np.allclose(_four_atan2(a, b), kept, rtol=1e-9, atol=1e-15)
    mats = Rotation.from_quat(a).inv() * Rotation.from_quat(b)
    moderate = (angles > 1e-3) & (angles < math.pi - 1e-3)
    assert np.allclose(mats.magnitude()[moderate], kept[moderate], rtol=1e-9)


def test_the_scalar_hot_path_computes_the_same():
    a, b, _ = _pairs(300, seed=6)
    kept = r.rotation_angle(a, b)
    assert all(_angle(x, y) == pytest.approx(k, rel=1e-12, abs=1e-15) for x, y,
               k in zip(a, b, kept))


def test_rotation_angle_of_single_quaternions_is_a_scalar():
    q = r.axis_angle_quat(np.array([0.0, 0.0, 1.0]), 0.3)
    angle = r.rotation_angle(np.array([0.0, 0.0, 0.0, 1.0]), q)
    assert np.ndim(angle) == 0 and angle == pytest.approx(0.3, abs=1e-15)
    assert r.rotation_angle(q, -q) == 0.0


def test_matrices_and_quaternions_round_trip():
    q = r.random_quaternions(500, 7)
    m = r.quat_to_matrix(q)
    assert np.allclose(m, Rotation.from_quat(q).as_matrix(), atol=1e-14)
    assert np.allclose(r.matrix_to_quat(m), r.canonical_sign(q), atol=1e-12)
    assert np.allclose(r.quat_to_matrix(r.quat_multiply(q, r.quat_conjugate(q))), np.eye(3),
                       atol=1e-14)


def test_rotvec_quat_is_the_axis_angle_rotation_and_the_identity_at_zero():
    from cage_ros.engine.rotations import axis_angle_quat, rotvec_quat

    rng = np.random.default_rng(3)
    v = rng.normal(size=(50, 3)) * rng.uniform(1e-6, 3.0, size=(50, 1))
    a = np.linalg.norm(v, axis=1)
    assert np.allclose(rotvec_quat(v), axis_angle_quat(v / a[:, None], a), atol=1e-15)
    assert np.array_equal(rotvec_quat(np.zeros(3)), [0.0, 0.0, 0.0, 1.0])
    assert np.array_equal(rotvec_quat(np.zeros((2, 3))), [[0.0, 0.0, 0.0, 1.0]] * 2)
