"""Oracle: frames and rotations in numpy over ``(N, …)`` arrays (wind axes, NED/ENU, Euler, quaternions).

The frames and their conventions: docs/reference/conventions.md.

Quaternions are ``(w, x, y, z)`` arrays of shape ``(N, 4)`` (MAVLink's order) rotating
body vectors into the local NED frame. The model frame is x north, y east, z up; NED is
``(x, y, −z)``; ENU is ``(y, x, z)``. Angles are radians. The production form is scalar,
:mod:`uavlink.core.frames`; tests compare the two.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "enu_from_model",
    "euler_from_quaternion",
    "matrix_from_quaternion",
    "ned_from_model",
    "quaternion_from_euler",
    "quaternion_multiply",
    "wind_axes",
    "wind_quaternion",
    "wrap_angle",
]

FloatArray = NDArray[np.float64]


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap to [−π, π)."""
    return np.asarray((np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi)


def wind_axes(chi: FloatArray, gamma: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit vectors ``e_V, e_χ, e_γ`` (each ``(N, 3)``, model frame; docs/reference/conventions.md).

    ``e_V`` is along the velocity, ``e_χ`` horizontal to its right (χ grows toward it) and
    ``e_γ`` completes the triad upward (γ grows toward it).
    """
    cc, sc = np.cos(chi), np.sin(chi)
    cg, sg = np.cos(gamma), np.sin(gamma)
    zero = np.zeros_like(cc)
    e_v = np.stack([cc * cg, sc * cg, sg], axis=-1)
    e_chi = np.stack([-sc, cc, zero], axis=-1)
    e_gamma = np.stack([-cc * sg, -sc * sg, cg], axis=-1)
    return e_v, e_chi, e_gamma


def ned_from_model(vec: FloatArray) -> FloatArray:
    """Model (x north, y east, z up) → NED; works for positions and velocities ``(..., 3)``."""
    v = np.asarray(vec, dtype=np.float64)
    return np.stack([v[..., 0], v[..., 1], -v[..., 2]], axis=-1)


def enu_from_model(vec: FloatArray) -> FloatArray:
    """Model (x north, y east, z up) → ENU (x east, y north, z up), as Foxglove expects."""
    v = np.asarray(vec, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], v[..., 2]], axis=-1)


def _axis_quaternion(angle: FloatArray, axis: int) -> FloatArray:
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    q = np.zeros((*half.shape, 4))
    q[..., 0] = np.cos(half)
    q[..., 1 + axis] = np.sin(half)
    return q


def quaternion_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a ⊗ b`` over the last axis."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_from_euler(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """ZYX (yaw, pitch, roll) Euler angles → quaternion, body → NED."""
    return quaternion_multiply(
        quaternion_multiply(_axis_quaternion(yaw, 2), _axis_quaternion(pitch, 1)),
        _axis_quaternion(roll, 0),
    )


def matrix_from_quaternion(q: FloatArray) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` of (normalised) quaternions."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def euler_from_quaternion(q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Quaternion → ZYX Euler ``(roll, pitch, yaw)``, yaw in [−π, π)."""
    r = matrix_from_quaternion(q)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    yaw = wrap_angle(np.arctan2(r[..., 1, 0], r[..., 0, 0]))
    return roll, pitch, yaw


def wind_quaternion(chi: FloatArray, gamma: FloatArray, phi: FloatArray) -> FloatArray:
    """Attitude of the wind axes in NED: yaw χ, pitch γ, roll (bank about the velocity) φ."""
    return quaternion_from_euler(phi, gamma, chi)
