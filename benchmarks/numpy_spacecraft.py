"""The spacecraft closed loop of scenario B as a plain NumPy per-step loop.

Written independently of the library (textbook 3-2-1 kinematics, Newton–Euler dynamics), so
it serves twice: as the side-by-side speed reference of the simulator benchmark, and, in
tests/test_reference_loop.py, as an independent answer the JAX simulator must reproduce.
A fair reference: vectors and matrices are NumPy arrays, constants are precomputed once.
"""

import math

import numpy as np

INERTIA = np.diag([1.0, 1.0, 0.8])
INERTIA_INV = np.linalg.inv(INERTIA)
ELEVATION = math.asin(1.0 / math.sqrt(3.0))
AZ = np.deg2rad([45.0, 135.0, 225.0, 315.0])
AXES = np.stack(
    [np.cos(ELEVATION) * np.cos(AZ), np.cos(ELEVATION) * np.sin(AZ), np.full(4, np.sin(ELEVATION))]
)
ALLOCATION = np.linalg.pinv(AXES)
KP = np.array([22.5, 18.0, 15.0])
KD = np.array([12.0, 9.0, 7.5])
REF_A = np.array([0.2, 0.15, 0.1])
REF_W = np.array([0.2, 0.15, 0.1])
REF_P = np.array([0.0, 0.5, 1.0])
U_MAX = 0.14


def reference(t):
    arg = REF_W * t + REF_P
    return REF_A * np.sin(arg), REF_A * REF_W * np.cos(arg)


def eta(t):
    e = np.ones(4)
    if 20.0 <= t <= 50.0:
        e[1] = 0.25
    if 10.0 <= t <= 35.0:
        e[2] = 0.5
    return e


def sensor_fault(t):
    fs = np.zeros(3)
    if 15.0 <= t <= 50.0:
        fs[0] = 0.035 * math.sin(0.6 * math.pi * (t - 15.0))
    if 20.0 <= t <= 55.0:
        fs[1] = -0.030 * math.cos(0.5 * math.pi * (t - 20.0))
    return fs


def rhs(x, torque_body):
    """theta'' from Newton–Euler: w = B(theta) theta', I w' = -w x I w + tau."""
    phi, th = x[0], x[1]
    dphi, dth, dpsi = x[3], x[4], x[5]
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    w = np.array([dphi - dpsi * st, dth * cp + dpsi * sp * ct, -dth * sp + dpsi * cp * ct])
    w_dot = INERTIA_INV @ (torque_body - np.cross(w, INERTIA @ w))
    # theta'' = W(theta) (w' - B'(theta, theta') theta'), B' written out by hand.
    b_dot_dtheta = np.array(
        [
            -dpsi * ct * dth,
            -dth * sp * dphi + dpsi * (cp * ct * dphi - sp * st * dth),
            -dth * cp * dphi + dpsi * (-sp * ct * dphi - cp * st * dth),
        ]
    )
    v = w_dot - b_dot_dtheta
    tt, sec = st / ct, 1.0 / ct
    ddtheta = np.array(
        [
            v[0] + sp * tt * v[1] + cp * tt * v[2],
            cp * v[1] - sp * v[2],
            sp * sec * v[1] + cp * sec * v[2],
        ]
    )
    return np.concatenate([x[3:6], ddtheta])


def sample(t: float, x: np.ndarray):
    """At sample time t: the measurement y (sensor faults on attitude), the PD command u and
    the body torque the wheels deliver (effectiveness applied)."""
    y = x.copy()
    y[:3] += sensor_fault(t)
    ref, dref = reference(t)
    tau = KP * (ref - y[:3]) + KD * (dref - y[3:6])
    u = np.clip(ALLOCATION @ tau, -U_MAX, U_MAX)
    return y, u, AXES @ (eta(t) * u)


def rk4_step(x: np.ndarray, torque: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of the plant with the torque held."""
    k1 = rhs(x, torque)
    k2 = rhs(x + 0.5 * dt * k1, torque)
    k3 = rhs(x + 0.5 * dt * k2, torque)
    k4 = rhs(x + dt * k3, torque)
    return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def simulate(horizon: float = 60.0, dt: float = 1e-3):
    """Scenario B from the reference state; returns (t, x, u_cmd) at every sample."""
    n = round(horizon / dt)
    ref0, dref0 = reference(0.0)
    x = np.concatenate([ref0, dref0])
    ts = np.empty(n + 1)
    xs = np.empty((n + 1, 6))
    us = np.empty((n + 1, 4))
    for k in range(n + 1):
        t = k * dt
        _, u, torque = sample(t, x)
        ts[k], xs[k], us[k] = t, x, u
        x = rk4_step(x, torque, dt)
    return ts, xs, us
