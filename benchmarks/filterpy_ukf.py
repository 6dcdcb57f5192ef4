"""filterpy's UKF (the most used Python Kalman library) on the same augmented model and the
same recorded telemetry as `mirrorfdi.observers.AugmentedUKF`: speed and accuracy side by
side (benchmark section ``filterpy_ukf``; filterpy is a benchmark-only dependency,
``pip install -e '.[bench]'``).

The augmented state z = (x, eta, fs) (13), transition one RK4 step of the textbook plant of
numpy_spacecraft.py with the wheel torques eta * u held and eta, fs random walks; measurement
y = x + (fs, 0, 0, 0); Q = diag(q) dt, R = diag(R) and P0 from the case study's `KALMAN`
settings; Merwe scaled sigma points with alpha = 1, beta = 2, kappa = 0, as ours. Per
sample: update with y_k, then predict to t_{k+1} with u_k, the order of ours, so both record
the same prior at each sample.
"""

import time

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy_spacecraft import AXES, rhs


def _transition(z, dt, u):
    x, eta = z[:6], z[6:10]
    torque = AXES @ (eta * u)
    k1 = rhs(x, torque)
    k2 = rhs(x + 0.5 * dt * k1, torque)
    k3 = rhs(x + 0.5 * dt * k2, torque)
    k4 = rhs(x + dt * k3, torque)
    out = z.copy()
    out[:6] = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def _measure(z):
    y = z[:6].copy()
    y[:3] += z[10:13]
    return y


def run(t, y, u, *, x_hat0, P0, q, R):
    """(prior state means (N, 13), wall seconds) of filterpy's UKF on telemetry (t, y, u)."""
    dt = float(t[1] - t[0])
    points = MerweScaledSigmaPoints(13, alpha=1.0, beta=2.0, kappa=0.0)
    ukf = UnscentedKalmanFilter(13, 6, dt, hx=_measure, fx=_transition, points=points)
    ukf.x = np.concatenate([x_hat0, np.ones(4), np.zeros(3)])
    ukf.P = np.diag(P0)
    ukf.Q = np.diag(q) * dt
    ukf.R = np.diag(R)
    # filterpy's update uses the sigma points its last predict drew; we start with an update
    ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
    priors = np.empty((len(t), 13))
    start = time.perf_counter()
    for k in range(len(t)):
        priors[k] = ukf.x
        ukf.update(y[k])
        ukf.predict(u=u[k])
    return priors, time.perf_counter() - start
