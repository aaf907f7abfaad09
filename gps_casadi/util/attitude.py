"""Numeric attitude helpers (numpy), matching the symbolic ones in :mod:`gps_casadi.expr`.

Conventions (pinned by tests against :mod:`scipy.spatial.transform`):
- quaternions are scalar first, q = [qw, qx, qy, qz], Hamilton product, q = q_{B/I};
- ``dcm(q)`` = C_{I/B}, so v_I = dcm(q) @ v_B (scipy: ``Rotation.from_quat(q, scalar_first=True)``);
- Euler angles are roll φ (x), pitch θ (y), yaw ψ (z) with C_{I/B} = R_z(ψ) R_y(θ) R_x(φ)
  (intrinsic z-y'-x''; scipy: ``Rotation.from_euler("ZYX", [ψ, θ, φ])``).
"""

from __future__ import annotations

import numpy as np


def euler_to_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ), angles in radians; broadcasts, returns (..., 4)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in radians of a (normalized) scalar-first quaternion; (..., 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x**2 + y**2))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2))
    return np.stack([roll, pitch, yaw], axis=-1)


def dcm(q: np.ndarray) -> np.ndarray:
    """C_{I/B}(q) for a scalar-first quaternion (3×3)."""
    w, x, y, z = np.asarray(q, dtype=float)
    return np.array(
        [
            [1 - 2 * (y**2 + z**2), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x**2 + z**2), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x**2 + y**2)],
        ]
    )


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q (scalar first)."""
    pw, pv = p[..., 0], p[..., 1:]
    qw, qv = q[..., 0], q[..., 1:]
    w = pw * qw - np.sum(pv * qv, axis=-1)
    v = pw[..., None] * qv + qw[..., None] * pv + np.cross(pv, qv)
    return np.concatenate([w[..., None], v], axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation from q0 (s = 0) to q1 (s = 1) along the shorter arc."""
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    d = float(q0 @ q1)
    if d < 0:  # q and -q are the same attitude: take the short way
        q1, d = -q1, -d
    s = np.asarray(s, dtype=float)[..., None]
    if d > 1 - 1e-12:
        out = (1 - s) * q0 + s * q1
    else:
        th = np.arccos(d)
        out = (np.sin((1 - s) * th) * q0 + np.sin(s * th) * q1) / np.sin(th)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
