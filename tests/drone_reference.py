"""An independent numpy implementation of the Bebop quadcopter model (Ferede et al.,
arXiv 2304.13460), written from the equations, not from the case file.

It shares no code with ett: rotation matrices are composed from the three elementary
rotations, the gyroscopic term is ``np.cross``, and the Euler-angle rates are *solved* from
``omega = E(phi, theta) d(phi, theta, psi)/dt`` instead of using the closed-form inverse that
the case file writes. Used by ``tests/test_drone_model.py`` and the collocation tests.
"""

from __future__ import annotations

import numpy as np

# The coefficients of the identified Bebop model, as listed in issue 14 (per unit mass, rpm).
COEF = dict(g=9.81, Ix=9.06e-4, Iy=1.242e-3, Iz=2.054e-3, kx=1.07933887e-5, ky=9.65250793e-6,
            kz=2.7862899e-5, kw=4.36301076e-8, kh=6.25501332e-2, kp=1.4119331e-9, kpv=-7.97101848e-3,
            kq=1.21601884e-9, kqv=1.29263739e-2, kr1=2.57035545e-6, kr2=4.10923364e-7, krr=8.12932607e-4,
            tau=0.06, wmin=3000.0, wmax=12000.0)

STATE = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r", "w1", "w2", "w3", "w4"]


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def body_to_world(phi, theta, psi):
    """Z-Y-X Euler angles: yaw psi, then pitch theta, then roll phi."""
    return rot_z(psi) @ rot_y(theta) @ rot_x(phi)


def euler_rate_matrix(phi, theta):
    """``E`` with body rates ``omega = E @ (phi', theta', psi')`` for Z-Y-X angles: the roll
    rate about body x, the pitch rate about the once-rolled y axis, the yaw rate about world z."""
    ex = np.array([1.0, 0.0, 0.0])
    ey = rot_x(phi).T @ np.array([0.0, 1.0, 0.0])
    ez = (rot_y(theta) @ rot_x(phi)).T @ np.array([0.0, 0.0, 1.0])
    return np.column_stack([ex, ey, ez])


def hover_speed(c=COEF) -> float:
    """The rotor speed (rpm) at which four equal rotors hold a level drone at rest:
    ``4 k_w W^2 = g``."""
    return float(np.sqrt(c["g"] / (4 * c["kw"])))


def command_for_speed(w, c=COEF):
    """The command in [-1, 1] whose steady rotor speed is ``w`` (rpm)."""
    return 2 * (np.asarray(w) - c["wmin"]) / (c["wmax"] - c["wmin"]) - 1


def rhs(state, u, c=COEF) -> np.ndarray:
    """Time derivative of the 16-state vector for commands ``u`` (4 values in [-1, 1])."""
    s = np.asarray(state, dtype=np.float64)
    pos, v, ang, om, w = s[0:3], s[3:6], s[6:9], s[9:12], s[12:16]
    phi, theta, psi = ang
    R = body_to_world(phi, theta, psi)
    vb = R.T @ v
    wc = c["wmin"] + (np.asarray(u) + 1) / 2 * (c["wmax"] - c["wmin"])
    wdot = (wc - w) / c["tau"]
    sw = w.sum()
    thrust = -c["kw"] * np.sum(w**2) - c["kh"] * (vb[0] ** 2 + vb[1] ** 2) - c["kz"] * vb[2] * sw
    force = np.array([-c["kx"] * vb[0] * sw, -c["ky"] * vb[1] * sw, thrust])
    w2 = w**2
    moment = np.array([
        c["kp"] * (w2 @ [1, -1, -1, 1]) + c["kpv"] * vb[1],
        c["kq"] * (w2 @ [1, 1, -1, -1]) + c["kqv"] * vb[0],
        c["kr1"] * (w @ [-1, 1, -1, 1]) + c["kr2"] * (wdot @ [-1, 1, -1, 1]) - c["krr"] * om[2],
    ])
    inertia = np.diag([c["Ix"], c["Iy"], c["Iz"]])
    omdot = np.linalg.solve(inertia, moment - np.cross(om, inertia @ om))
    angdot = np.linalg.solve(euler_rate_matrix(phi, theta), om)
    vdot = np.array([0.0, 0.0, c["g"]]) + R @ force
    return np.concatenate([v, vdot, angdot, omdot, wdot])
