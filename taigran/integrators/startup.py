"""Starting an integrator: r_2 from the force and, for Gear-5, r_3..r_5 from the force's time derivatives.

Starting Gear with r_3 = r_4 = r_5 = 0 costs orders of magnitude of accuracy (MODEL.md), so the
derivatives of the acceleration are taken by central differences over +-h, +-2h (h = dt) of a
short RK4 probe of the trajectory. One procedure for every engine: it only needs the
engine's acceleration at given positions and velocities.
"""

from collections.abc import Callable

import numpy as np

Accel = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (x, v) of shape (B, N, 2) -> a (B, N, 2)


def start_up(r: np.ndarray, dts: np.ndarray, free: np.ndarray, accel: Accel, order: int) -> np.ndarray:
    """The scaled derivatives (6, B, N, 2) to start from, given r_0 and r_1 in ``r``.

    ``free`` (B, N, 2) is 0 on held coordinates; ``accel(x, v)`` the engine's acceleration."""
    r = r.copy()
    dt = dts[:, None, None]
    x0, v0 = r[0].copy(), r[1] / dt
    a0 = accel(x0, v0)
    r[2] = 0.5 * dt**2 * a0
    if order > 3:
        acc = {0: a0}
        for sign in (1, -1):
            x, v = x0.copy(), v0.copy()
            sub = 8
            h = sign * dt / sub
            for k in range(1, 2 * sub + 1):
                x, v = _rk4(accel, free, x, v, h)
                if k % sub == 0:
                    acc[sign * (k // sub)] = accel(x, v)
        am2, am1, ap1, ap2 = acc[-2], acc[-1], acc[1], acc[2]
        a1 = (am2 - 8 * am1 + 8 * ap1 - ap2) / (12 * dt)
        a2 = (-am2 + 16 * am1 - 30 * a0 + 16 * ap1 - ap2) / (12 * dt**2)
        a3 = (-am2 + 2 * am1 - 2 * ap1 + ap2) / (2 * dt**3)
        r[3] = dt**3 / 6 * a1
        r[4] = dt**4 / 24 * a2
        r[5] = dt**5 / 120 * a3
    r[0], r[1] = x0, v0 * dt
    return r


def _rk4(accel: Accel, f: np.ndarray, x, v, h):
    k1x, k1v = v * f, accel(x, v)
    k2x, k2v = (v + 0.5 * h * k1v) * f, accel(x + 0.5 * h * k1x, v + 0.5 * h * k1v)
    k3x, k3v = (v + 0.5 * h * k2v) * f, accel(x + 0.5 * h * k2x, v + 0.5 * h * k2v)
    k4x, k4v = (v + h * k3v) * f, accel(x + h * k3x, v + h * k3v)
    return (
        x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x),
        v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v),
    )
