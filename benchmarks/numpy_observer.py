"""The case study's adaptive observer as plain NumPy, co-simulated in the scenario B loop.

The same maths as `mirrorfdi.observers.AdaptiveObserver` on the spacecraft, written
independently of the library's JAX code: only the observer's *parameters* are read from an
`AdaptiveObserver` instance (converted to NumPy once), and the spacecraft model is the
textbook one of numpy_spacecraft.py. It serves twice, like that file: as the speed reference
of the `observer` benchmark section, and, in tests/test_numpy_observer.py, as an independent
answer the JAX co-simulation must reproduce.

The observer (state estimate x_hat, weights W_a, W_s, fixed features phi_a = (u / u_s, 1)
and phi_s = (1), or the learned features of the case study, `NumpyMLP`; the actuator
features times the constant vector of `Rescaled` where the observer has one, as the case
study's has for its bias feature):

    fa_hat = W_a^T phi_a,   fs_hat = W_s^T phi_s,   r = y - (x_hat + E fs_hat),
    x_hat' = f(x_hat) + g(x_hat) (u + fa_hat) + L r,
    z = g(x_hat)^T M L r,
    W_a' = gamma_a K_a^-1 (phi_a z^T) / (1 + |phi_a|^2 / c^2) - sigma_a W_a,
    W_s' = gamma_s K_s^-1 (phi_s (E^T r)^T) / (1 + |phi_s|^2 / c^2) - sigma_s W_s,

column by column, K_j the Hessian of the elastic-net potential
beta/2 xi_j |w_j|^2 + alpha sqrt(|w_j|^2 + eps) (the identity for gradient descent), inverted
in closed form. One sample is RK4 on the joint state (x_hat, W_a, W_s), packed into one flat
vector (see `NumpyObserver`), with y and u held: ``substeps`` RK4 steps of dt / substeps, as
the `AdaptiveObserver` is set (one where it has no such setting). A fair reference: arrays,
constants precomputed once.
"""

import math

import numpy as np
from numpy_spacecraft import AXES, INERTIA_INV, reference, rhs, rk4_step, sample

N_STATES, N_OUTPUTS, N_INPUTS, N_SENSOR = 6, 6, 4, 3
PER_TORQUE = INERTIA_INV @ AXES  # body angular acceleration per unit wheel torque (3 x 4)


def euler_rates_matrix(theta):
    """W(theta) with theta' = W(theta) w: the textbook inverse of the 3-2-1 kinematics."""
    sp, cp = math.sin(theta[0]), math.cos(theta[0])
    tt, sec = math.tan(theta[1]), 1.0 / math.cos(theta[1])
    return np.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp * sec, cp * sec]])


def _map_columns(mirror_map, n_channels):
    """Per-column (alpha, eps, beta xi) of a mirror map. The identity (`Euclidean`) is the
    elastic net with alpha = 0 and beta xi = 1, for which the closed form below returns v
    exactly (a = 1, no rank-one term)."""
    name = type(mirror_map).__name__
    if name == "Euclidean":
        return np.zeros(n_channels), np.ones(n_channels), np.ones(n_channels)
    if name == "ElasticNet":
        beta_xi = float(mirror_map.beta) * np.asarray(mirror_map.xi, dtype=float)
        if beta_xi.shape != (n_channels,):
            raise ValueError(f"xi must have {n_channels} entries, got {beta_xi.shape}.")
        return (
            np.full(n_channels, float(mirror_map.alpha)),
            np.full(n_channels, float(mirror_map.eps)),
            beta_xi,
        )
    raise TypeError(f"no NumPy form of the mirror map {name}.")


class NumpyObserver:
    """The adaptive observer of the spacecraft, with parameters read from ``observer`` (an
    `AdaptiveObserver` with `InputAndBias` actuator and `Constant` sensor features, or
    learned ones, the actuator features possibly `Rescaled`, as built by
    `mirrorfdi.casestudies.spacecraft.observer`).

    The two weight matrices are held as the columns of one (5 x 7) matrix W = [W_a | W_s],
    W_s (1 x 3) in row 0 of the last three columns and zeros below it: the law and the
    inverse Hessian are column by column, so one pass serves both, and the padding stays
    exactly zero (its features are zero). The flat state is (x_hat, W row-major).
    """

    def __init__(self, observer):
        features_a, features_s = observer.actuator_features, observer.sensor_features
        # `Rescaled` actuator features: the wrapped map's features times a constant vector
        self.scale_a = np.asarray(getattr(features_a, "scale", 1.0), dtype=float)
        features_a = getattr(features_a, "features", features_a)
        names = (type(features_a).__name__, type(features_s).__name__)
        if names == ("LearnedFeatures", "LearnedFeatures"):
            self.learned = True
            self.phi_a, self.phi_s = NumpyMLP(features_a), NumpyMLP(features_s)
            self.n_a, self.n_s = features_a.n_features, features_s.n_features
        elif names == ("InputAndBias", "Constant") and features_a.n_inputs == N_INPUTS:
            self.learned = False
            self.input_scale = float(features_a.input_scale)
            self.n_a, self.n_s = N_INPUTS + 1, 1  # features per channel
        else:
            raise TypeError(
                "features must be InputAndBias(4) and Constant(), or two LearnedFeatures; got "
                f"{names}."
            )
        self.gain = np.asarray(observer.gain, dtype=float)
        metric = np.asarray(observer.metric, dtype=float)
        if self.gain.shape != (N_STATES, N_OUTPUTS) or metric.shape != (N_STATES, N_STATES):
            raise ValueError(f"gain and metric must be 6 x 6, got {self.gain.shape}.")
        # z = g^T M L r needs only rows 3:6 of M L (g is zero on the attitude rows).
        self.metric_gain = (metric @ self.gain)[3:6]
        gamma_a = np.asarray(observer.gamma_a, dtype=float)
        gamma_s = np.asarray(observer.gamma_s, dtype=float)
        self.sigma_a, self.sigma_s = float(observer.sigma_a), float(observer.sigma_s)
        self.c2 = None if observer.normalisation is None else float(observer.normalisation) ** 2
        self.x_hat0 = np.asarray(observer.x_hat0, dtype=float)
        self.substeps = int(getattr(observer, "substeps", 1))  # RK4 steps per sample
        self.warmup = float(getattr(observer, "warmup", 0.0))  # s with the weights held
        self.rows, self.cols = max(self.n_a, self.n_s), N_INPUTS + N_SENSOR
        # Per column of W: rate, sigma and the mirror map's constants.
        self.gamma = np.concatenate([gamma_a, gamma_s])
        self.sigma = np.concatenate(
            [np.full(N_INPUTS, self.sigma_a), np.full(N_SENSOR, self.sigma_s)]
        )
        alpha_a, eps_a, beta_xi_a = _map_columns(observer.actuator_map, N_INPUTS)
        alpha_s, eps_s, beta_xi_s = _map_columns(observer.sensor_map, N_SENSOR)
        self.alpha = np.concatenate([alpha_a, alpha_s])
        self.eps = np.concatenate([eps_a, eps_s])
        self.beta_xi = np.concatenate([beta_xi_a, beta_xi_s])
        self.alpha_eps = self.alpha * self.eps
        self.size = N_STATES + self.rows * self.cols
        zeros = np.zeros
        self.wa0 = zeros((self.n_a, N_INPUTS)) if observer.wa0 is None else np.asarray(observer.wa0)
        self.ws0 = zeros((self.n_s, N_SENSOR)) if observer.ws0 is None else np.asarray(observer.ws0)
        # structural zeros of W_a (`actuator_mask`), padded with ones: the gradient step is
        # masked, and with the masked weights at zero so is the inverse Hessian's output
        self.mask = np.ones((self.rows, self.cols))
        if getattr(observer, "actuator_mask", None) is not None:
            self.mask[: self.n_a, :N_INPUTS] = np.asarray(observer.actuator_mask)
        if getattr(observer, "sensor_mask", None) is not None:
            raise TypeError("the NumPy observer has no sensor mask.")

    def init(self):
        """The flat joint state at the first sample: x_hat0 and the initial weights."""
        return self.pack(self.x_hat0, self.wa0, self.ws0)

    def pack(self, x_hat, wa, ws):
        """The flat state of (x_hat, W_a, W_s)."""
        w = np.zeros((self.rows, self.cols))
        w[: self.n_a, :N_INPUTS], w[: self.n_s, N_INPUTS:] = wa, ws
        return np.concatenate([np.asarray(x_hat, dtype=float), w.ravel()])

    def unpack(self, state):
        """(x_hat, W_a, W_s) of a flat state, or of a stack of them (last axis flat)."""
        lead = state.shape[:-1]
        w = state[..., N_STATES:].reshape(*lead, self.rows, self.cols)
        return (
            state[..., :N_STATES],
            w[..., : self.n_a, :N_INPUTS],
            w[..., : self.n_s, N_INPUTS:],
        )

    def inverse_hessian(self, w, v):
        """Column j: K_j^-1 v_j, K_j = a_j I - b_j w_j w_j^T with s_j = sqrt(|w_j|^2 + eps_j),
        a_j = beta xi_j + alpha_j / s_j, b_j = alpha_j / s_j^3 (Sherman-Morrison), where
        a_j - b_j |w_j|^2 = beta xi_j + alpha_j eps_j / s_j^3 is written without cancellation."""
        s = np.sqrt((w * w).sum(axis=0) + self.eps)
        s3 = s * s * s
        coef = (self.alpha / s3) * (w * v).sum(axis=0) / (self.beta_xi + self.alpha_eps / s3)
        return (v + coef * w) / (self.beta_xi + self.alpha / s)

    def column_features(self, x_hat, u):
        """(phi_a, phi_s, features, column_scale): ``features`` (rows x 7) holds each column's
        feature vector (zero-padded), ``column_scale`` its normalisation."""
        if self.learned:
            phi_a, phi_s = self.scale_a * self.phi_a(x_hat, u), self.phi_s(x_hat, u)
        else:
            phi_a, phi_s = self.scale_a * np.append(u / self.input_scale, 1.0), np.ones(1)
        features = np.zeros((self.rows, self.cols))
        features[: self.n_a, :N_INPUTS] = phi_a[:, None]
        features[: self.n_s, N_INPUTS:] = phi_s[:, None]
        features *= self.mask
        if self.c2 is None:
            column_scale = 1.0
        else:
            column_scale = np.concatenate(
                [
                    np.full(N_INPUTS, 1.0 / (1.0 + (phi_a @ phi_a) / self.c2)),
                    np.full(N_SENSOR, 1.0 / (1.0 + (phi_s @ phi_s) / self.c2)),
                ]
            )
        return phi_a, phi_s, features, column_scale

    def rates(self, state, y, u, cached=None, adapt=True):
        """The joint vector field with y, u held (the weights' part zero unless ``adapt``).
        Fixed features depend on u only, so the step passes them in ``cached``; learned ones
        are evaluated at this x_hat."""
        x_hat = state[:N_STATES]
        w = state[N_STATES:].reshape(self.rows, self.cols)
        phi_a, phi_s, features, column_scale = cached or self.column_features(x_hat, u)
        fa_hat = phi_a @ w[: self.n_a, :N_INPUTS]
        r = y - x_hat
        r[:3] -= phi_s @ w[: self.n_s, N_INPUTS:]  # fs_hat = W_s^T phi_s
        x_dot = rhs(x_hat, AXES @ (u + fa_hat)) + self.gain @ r
        # g(x)^T v = PER_TORQUE^T W(theta)^T v[3:6]
        z = PER_TORQUE.T @ (euler_rates_matrix(x_hat).T @ (self.metric_gain @ r))
        error = np.concatenate([z, r[:3]])  # z for the actuator columns, E^T r for the sensor
        w_dot = column_scale * self.inverse_hessian(w, features * (self.gamma * error))
        w_dot -= self.sigma * w
        if not adapt:
            w_dot[:] = 0.0
        return np.concatenate([x_dot, w_dot.ravel()])

    def step(self, state, y, u, dt, adapt=True):
        """``substeps`` RK4 steps of dt / substeps with y and u held (one by default); the
        weights held unless ``adapt`` (during the observer's warm-up)."""
        cached = None if self.learned else self.column_features(None, u)
        h = dt / self.substeps
        half = 0.5 * h
        for _ in range(self.substeps):
            k1 = self.rates(state, y, u, cached, adapt)
            k2 = self.rates(state + half * k1, y, u, cached, adapt)
            k3 = self.rates(state + half * k2, y, u, cached, adapt)
            k4 = self.rates(state + h * k3, y, u, cached, adapt)
            state = state + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return state


class NumpyMLP:
    """`LearnedFeatures` in NumPy: phi = (T (concat(v[skip] / c, tanh-MLP(z0)) - m), 1) with
    v = (x_hat, u) and z0 = (v - mu) / s. Only the arrays are read from the JAX module."""

    def __init__(self, features):
        self.layers = [
            (np.asarray(layer.weight, dtype=float), np.asarray(layer.bias, dtype=float))
            for layer in features.layers
        ]
        self.mean = np.asarray(features.input_mean, dtype=float)
        self.std = np.asarray(features.input_std, dtype=float)
        self.skip = list(features.passthrough)
        self.skip_scale = np.asarray(features.passthrough_scale, dtype=float)
        self.out_mean = np.asarray(features.output_mean, dtype=float)
        self.transform = np.asarray(features.output_transform, dtype=float)

    def __call__(self, x_hat, u):
        v = np.concatenate([x_hat, u])
        z = (v - self.mean) / self.std
        for weight, bias in self.layers:
            z = np.tanh(weight @ z + bias)
        body = self.transform @ (
            np.concatenate([v[self.skip] / self.skip_scale, z]) - self.out_mean
        )
        return np.append(body, 1.0)


def simulate(observer, horizon: float = 60.0, dt: float = 1e-3, *, t0: float = 0.0, x0=None):
    """Scenario B closed loop with ``observer`` (a `NumpyObserver`) stepped every sample.

    The simulator's sampled-data convention: at t_k = t0 + k dt measure y_k, command u_k,
    then step the plant (u_k and the faults held) and the observer (y_k, u_k held). The plant
    starts at ``x0`` (default: the reference state at t0), the observer at its own start.
    Returns (t, x, u_cmd, obs) at every sample, obs the flat observer state *before* the step
    at that sample (`NumpyObserver.unpack` splits it).
    """
    n = round(horizon / dt)
    if x0 is None:
        ref0, dref0 = reference(t0)
        x0 = np.concatenate([ref0, dref0])
    x = np.array(x0, dtype=float)
    xo = observer.init()
    ts = np.empty(n + 1)
    xs = np.empty((n + 1, 6))
    us = np.empty((n + 1, 4))
    obs = np.empty((n + 1, observer.size))
    for k in range(n + 1):
        t = t0 + k * dt
        y, u, torque = sample(t, x)
        ts[k], xs[k], us[k], obs[k] = t, x, u, xo
        if k == n:
            break  # the last sample is recorded, its step discarded
        x = rk4_step(x, torque, dt)
        xo = observer.step(xo, y, u, dt, adapt=(k + 0.5) * dt >= observer.warmup)
    return ts, xs, us, obs
