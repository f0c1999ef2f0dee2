"""Compiled inner loop of the motor's closed loop (numba): the rotor's Lie-group Runge-Kutta
step of :func:`gridvision.motor.sim.rkmk4_step`, repeated (the numpy version costs ~190 us a
step, this one ~15 us a call).  In a file of its own so that its on-disk cache survives edits
of :mod:`gridvision.motor.sim`."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["rkmk4_kernel"]


@njit(cache=True)
def _k_cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def _k_exp(o):
    th2 = o[0] * o[0] + o[1] * o[1] + o[2] * o[2]
    K = np.array([[0.0, -o[2], o[1]], [o[2], 0.0, -o[0]], [-o[1], o[0], 0.0]])
    if th2 < 1e-24:
        return np.eye(3) + K
    th = np.sqrt(th2)
    return np.eye(3) + (np.sin(th) / th) * K + ((1.0 - np.cos(th)) / th2) * (K @ K)


@njit(cache=True)
def _k_dexpinv(o, v):
    th2 = o[0] * o[0] + o[1] * o[1] + o[2] * o[2]
    if th2 < 1e-8:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        th = np.sqrt(th2)
        c = (1.0 - 0.5 * th / np.tan(0.5 * th)) / th2
    ox = _k_cross(o, v)
    return v + 0.5 * ox + c * _k_cross(o, ox)


@njit(cache=True)
def _k_accel(R, w, tau, J, Jinv, b):
    return Jinv @ (R.T @ tau - _k_cross(w, J @ w) - b * w)


@njit(cache=True)
def rkmk4_kernel(R, w, tau, J, Jinv, b, h, n):
    """:func:`gridvision.motor.sim.rkmk4_step` ``n`` times with step ``h`` (s): ``R`` (3, 3)
    R_stator_from_rotor, ``w`` (3,) body rad/s, ``tau`` (3,) stator N m, ``J``, ``Jinv`` (3, 3)
    kg m^2, ``b`` (3,) N m s/rad; compiled, the same arithmetic."""
    for _ in range(n):
        k1w = _k_accel(R, w, tau, J, Jinv, b)
        o2 = 0.5 * h * w
        w2 = w + 0.5 * h * k1w
        k2o = _k_dexpinv(o2, w2)
        k2w = _k_accel(R @ _k_exp(o2), w2, tau, J, Jinv, b)
        o3 = 0.5 * h * k2o
        w3 = w + 0.5 * h * k2w
        k3o = _k_dexpinv(o3, w3)
        k3w = _k_accel(R @ _k_exp(o3), w3, tau, J, Jinv, b)
        o4 = h * k3o
        w4 = w + h * k3w
        k4o = _k_dexpinv(o4, w4)
        k4w = _k_accel(R @ _k_exp(o4), w4, tau, J, Jinv, b)
        R = R @ _k_exp((h / 6.0) * (w + 2.0 * k2o + 2.0 * k3o + k4o))
        w = w + (h / 6.0) * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    return R, w
