r"""The estimator of a case that ships no trained one: fixed features, an LMI gain, and
adaptation gains that follow from the model.

Features, per channel (`AdaptiveObserver` masks): an actuator channel $j$ sees its own
input and a constant, $\phi_{a,j} = s_j\,(u_j / u_{s,j},\ 1)$, a sensor channel a constant
$\phi_{s,j} = \sigma_j$, where $u_{s,j}$ and $s_j = u_{s,j}$ are the input's scale and
$\sigma_j$ the sensor channel's (`EstimatorSettings`). A fault of its channel's scale then
has weight 1, so one elastic-net map serves every model, and $w = \eta_j - 1$ on the input
feature is a loss of effectiveness.

Gain $L$ and metric $M$: the contraction LMI along a nominal run (`design_observer_gain`)
at the case's rate $\lambda$. Adaptation gains: with the error $e = x - \hat x$ quasi-static
under a fault-estimate error $\delta$, the linearised loop gives

$$e = -(A - LC)^{-1} G_j \delta_j,\qquad
\dot\delta_j = -\gamma_{a,j}\,\|\phi_{a,j}\|^2\,k_{a,j}\,\delta_j,\quad
k_{a,j} = -G_j^T M L C (A - LC)^{-1} G_j,$$

and for a sensor channel ($r = C e + E_j \delta_j$, $e = (A - LC)^{-1} L E_j \delta_j$)
$k_{s,j} = E_j^T (I + C (A - LC)^{-1} L) E_j$. $\gamma_j = \rho / (k_j \overline{\|\phi_j\|^2})$,
$k_j$ the median over the nominal samples, sets a channel's adaptation rate to $\rho$: for
the actuators by default $\lambda / 4$, the rate at which the second-order loop of state
error and weight error is critically damped; for the sensors 40 times slower
(`SENSOR_RATE_RATIO`: a constant bias and an offset of the state estimate look alike in
steady state, and a fast sensor law takes up input faults as biases). A $k_j$ near zero
is a channel whose constant fault the outputs cannot tell from a state offset in steady
state; it is held at a tenth of the largest.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import DivergenceError
from ._case import Case
from ._settings import DecisionSettings, EstimatorSettings

#: RK4 steps are no longer than this share of the fastest time constant of the error
#: dynamics $A - LC$ along the nominal run: at $h|\mu| = 0.5$ RK4's relative error per step
#: on that mode is about $(h\mu)^5 / 5! = 2.6 \cdot 10^{-4}$.
STEP_SHARE = 0.5


def _rms(a, axis=0):
    return np.sqrt(np.mean(np.square(a), axis=axis))


def _linearised(model, xs, us):
    from ..observers._contraction import _jacobians

    a, c = _jacobians(model, xs, us)
    g = np.asarray(jax.vmap(model.actuator_fault_map)(jnp.asarray(xs)))
    return a, c, g


def adaptation_gains(model, design, xs, us, phi_a2, phi_s2, rate, sensor_rate):
    r"""$\gamma_a$ (m,), $\gamma_s$ (q,) and the loop gains $k_a$, $k_s$ of the module
    docstring, at the nominal samples ``xs`` (N, n), ``us`` (N, m), for features of mean
    squared norm ``phi_a2`` (m,), ``phi_s2`` (q,), the actuator channels adapting at
    ``rate`` and the sensor channels at ``sensor_rate`` (1/s)."""
    a, c, g = _linearised(model, xs, us)
    lg, mg = np.asarray(design.gain), np.asarray(design.metric)
    e = np.asarray(model.sensor_fault_matrix())
    ka, ks = [], []
    for ak, ck, gk in zip(a, c, g):
        closed_inv = np.linalg.inv(ak - lg @ ck)
        ka.append(np.diag(-gk.T @ mg @ lg @ ck @ closed_inv @ gk))
        ks.append(np.diag(e.T @ (np.eye(ck.shape[0]) + ck @ closed_inv @ lg) @ e))
    ka, ks = np.median(ka, axis=0), np.median(ks, axis=0)
    for k in (ka, ks):
        k[:] = np.maximum(k, 0.1 * k.max()) if k.size and k.max() > 0 else 1.0
    return rate / (ka * phi_a2), sensor_rate / (ks * phi_s2), ka, ks


@dataclasses.dataclass(frozen=True)
class CaseEstimator:
    """A case's estimator, built once (`build_estimator`) and run on any record
    (`observe`). ``info`` says what it was built from, for the report."""

    case: Case
    settings: EstimatorSettings
    decisions: DecisionSettings
    observer: object  # AdaptiveObserver or an augmented Kalman filter, x_hat0 set per record
    input_scale: np.ndarray
    sensor_scale: np.ndarray
    info: dict
    #: (p,) the outputs' noise stds that whiten residuals: the case's [noise], else a
    #: thousandth of each output's RMS along the nominal run
    output_noise: np.ndarray

    @property
    def method(self) -> str:
        return self.settings.method

    def initial_state(self, y0) -> np.ndarray:
        """The state whose outputs are nearest ``y0`` (Gauss-Newton from the case's initial
        state, least-norm steps): the whole state when the outputs determine it."""
        model = self.case.model
        x = jnp.asarray(self.case.initial_state, dtype=float)
        y0 = jnp.asarray(y0, dtype=float)
        for _ in range(8):
            r = y0 - model.h(x)
            step = jnp.linalg.lstsq(jax.jacfwd(model.h)(x), r)[0]
            x = x + step
            if float(jnp.linalg.norm(step)) <= 1e-12 * (1.0 + float(jnp.linalg.norm(x))):
                break
        return np.asarray(x)

    def observe(self, t, y, u) -> dict[str, np.ndarray]:
        """The estimates on one record (t (N,) s, y (N, p), u (N, m) in the model's units),
        with eta_hat and the excitation (N, m) of every faulty input."""
        from ..decisions import excitation
        from ..observers import observe_telemetry

        model = self.case.model
        complete = np.isfinite(y).all(axis=1)
        obs = eqx.tree_at(
            lambda o: o.x_hat0,
            self.observer,
            jnp.asarray(self.initial_state(y[int(np.argmax(complete))])),
        )
        try:
            run = observe_telemetry(model, obs, t, y, u)
            run = run.raise_if_diverged()
        except DivergenceError as err:
            raise DivergenceError(
                f"{err} Check the telemetry's units against the case file's model (and its "
                "[telemetry] scale)."
            ) from err
        out = run.arrays()
        out["eta_hat"] = self.effectiveness(out["t"], np.asarray(run.u), out["fa_hat"])
        out["excitation"] = excitation(
            out["t"],
            np.asarray(run.u)[:, list(model.actuator_fault_inputs)],
            window=self.decisions.eta_window_s,
            smooth=self.decisions.eta_smooth_s,
        )
        return out

    def effectiveness(self, t, u, fa_hat) -> np.ndarray:
        """eta_hat (N, m) of the actuator-fault estimates ``fa_hat`` (N, m) under the inputs
        ``u`` (N, n_inputs), each channel gated by its own excitation bound."""
        from ..decisions import effectiveness

        model, d = self.case.model, self.decisions
        faulty = np.asarray(u)[:, list(model.actuator_fault_inputs)]
        window = {"window": d.eta_window_s, "smooth": d.eta_smooth_s}
        # effectiveness takes one bound, so gate column by column
        return np.stack(
            [
                effectiveness(
                    t,
                    faulty[:, [j]],
                    fa_hat[:, [j]],
                    min_excitation=float(d.min_excitation[j]),
                    **window,
                )[:, 0]
                for j in range(model.n_actuator_faults)
            ],
            axis=1,
        ).reshape(len(t), model.n_actuator_faults)


def _kalman(case: Case, s: EstimatorSettings, sensor_scale, x_scale, noise):
    r"""The augmented filters' diagonals over $z = (x, \eta, f_s)$, from the same rates as
    the adaptive observer's: random walks per s of $\rho_a\,0.1^2$ for $\eta$ and
    $\rho_s \sigma^2$ for $f_s$ (over one adaptation time constant, a walk of 0.1 in
    effectiveness and of one sensor scale), $\lambda\,(10^{-4} x)^2$ for the states;
    $P_0$ = (1e-2 x)^2, 1e-2, (0.1 sigma)^2. On the spacecraft (rho_a = 1.25 1/s) this
    gives 1.25e-2 for eta, near its tuned 1e-2. A start, not a tuned choice."""
    from ..observers import AugmentedEKF, AugmentedUKF

    m = case.model.n_actuator_faults
    p0 = np.concatenate([(1e-2 * x_scale) ** 2, np.full(m, 1e-2), (0.1 * sensor_scale) ** 2])
    q = np.concatenate(
        [
            s.rate * (1e-4 * x_scale) ** 2,
            np.full(m, s.adaptation_rate * 1e-2),
            s.sensor_adaptation_rate * sensor_scale**2,
        ]
    )
    r = np.maximum(noise, 1e-3 * sensor_scale) ** 2  # a filter needs R > 0
    cls = AugmentedEKF if s.method == "ekf" else AugmentedUKF
    return cls(
        x_hat0=jnp.asarray(case.initial_state),
        P0=jnp.asarray(p0),
        q=jnp.asarray(q),
        R=jnp.asarray(r),
    )


def channel_scales(case: Case, settings: EstimatorSettings, nominal):
    """Each faulty input's scale (its RMS along the fault-free run ``nominal``) and each
    sensor channel's (ten noise stds; without noise, a thousandth of its output's RMS),
    unless ``[estimator]`` gives them: (m,), (q,) in the model's units."""
    model = case.model
    us, ys = np.asarray(nominal.u_cmd), np.asarray(nominal.y)
    u_rms = _rms(us[:, list(model.actuator_fault_inputs)])
    input_scale = (
        settings.input_scale
        if settings.input_scale is not None
        else np.where(u_rms > 0, u_rms, 1.0)
    )
    e = np.abs(np.asarray(model.sensor_fault_matrix()))
    fallback = 1e-3 * np.maximum(e.T @ _rms(ys), 1e-9)
    sensor_scale = (
        settings.sensor_scale
        if settings.sensor_scale is not None
        else np.where(case.noise_std @ e > 0, 10.0 * (case.noise_std @ e), fallback)
    )
    return input_scale, sensor_scale


def _features(case: Case, trained, input_scale, sensor_scale, xs, us):
    """The feature maps, their masks, priors and mean squared norms along the nominal
    samples: the fixed per-channel ones, or those `train_case` wrote into ``trained``."""
    import jax

    from ..observers import ChannelConstants, ChannelInputAndBias, channel_mask

    model = case.model
    m, q = model.n_actuator_faults, model.n_sensor_faults
    faulty = list(model.actuator_fault_inputs)
    if trained is None:
        # channel j: its own input and a constant of its scale; sensor j: a constant of its
        # scale
        phi_a2 = np.mean(us[:, faulty] ** 2, axis=0) + input_scale**2
        return (
            ChannelInputAndBias(faulty, input_scale),
            ChannelConstants(sensor_scale),
            channel_mask(m, 2),
            channel_mask(q, 1),
            (None, None),
            (phi_a2, sensor_scale**2),
        )
    from ..learning import load_estimators
    from ..observers import Rescaled

    est_a, est_s, meta = load_estimators(trained, model)
    # the networks' features are dimensionless; times the channels' scale, a fault of that
    # scale has a weight of order one, as with the fixed features, so that the elastic net
    # (alpha, eps) means the same: unscaled, the three-tank's weights were 1e-5, below
    # sqrt(eps), where the map's curvature alpha / sqrt(eps) slowed MD a hundredfold
    s_a, s_s = float(np.median(input_scale)), float(np.median(sensor_scale))
    phi_a = Rescaled(est_a.features, np.full(est_a.features.n_features, s_a))
    phi_s = Rescaled(est_s.features, np.full(est_s.features.n_features, s_s))
    priors = (est_a.w / s_a, est_s.w / s_s) if meta.get("prior") else (None, None)
    norms = []
    for phi in (phi_a, phi_s):
        values = jax.vmap(phi)(jnp.asarray(xs), jnp.asarray(us))
        norms.append(float(np.mean(np.sum(np.square(np.asarray(values)), axis=1))))
    return (
        phi_a,
        phi_s,
        None,
        None,
        priors,
        (np.full(m, norms[0]), np.full(q, norms[1])),
    )


def build_estimator(
    case: Case,
    settings: EstimatorSettings,
    decisions: DecisionSettings,
    nominal,
    sample_step,
) -> CaseEstimator:
    """The estimator of ``settings.method`` for ``case``, its scales and gains from the
    fault-free closed loop ``nominal`` (a `Trajectory` at the operating points), integrating
    records sampled every ``sample_step`` s; with the fixed features, or the learned ones
    of the `train_case` folder ``settings.trained`` (MD and GD only)."""
    from .._core.compilation import design_cache_dir
    from ..adaptation import ElasticNet
    from ..observers import (
        AdaptiveObserver,
        design_observer_gain,
    )

    model = case.model
    s = settings
    trained = s.trained
    xs, us, ys = (np.asarray(a) for a in (nominal.x, nominal.u_cmd, nominal.y))
    m, q = model.n_actuator_faults, model.n_sensor_faults
    input_scale, sensor_scale = channel_scales(case, s, nominal)
    y_rms = _rms(ys)
    info = {
        "input_scale": dict(zip(model.actuator_fault_names, input_scale.tolist())),
        "sensor_scale": dict(zip(model.sensor_fault_names, sensor_scale.tolist())),
        "nominal_samples": int(len(xs)),
    }
    output_noise = np.where(case.noise_std > 0, case.noise_std, 1e-3 * np.maximum(y_rms, 1e-9))
    if trained is not None and s.method not in ("md", "gd"):
        raise ValueError(
            f"learned features are for the adaptive observers (md, gd), not {s.method}: the "
            "filters estimate eta and the sensor faults as states."
        )
    info["features"] = "fixed" if trained is None else f"learned ({trained})"
    if s.method in ("ekf", "ukf"):  # no gain to design: one RK4 step per sample
        x_scale = np.maximum(_rms(xs), 1e-9)
        obs = _kalman(case, s, sensor_scale, x_scale, case.noise_std)
        info |= {"substeps": 1}
        return CaseEstimator(case, s, decisions, obs, input_scale, sensor_scale, info, output_noise)
    design = design_observer_gain(model, xs, us, rate=s.rate, cache=design_cache_dir())
    a, c, _ = _linearised(model, xs, us)
    fastest = max(
        float(np.abs(np.linalg.eigvals(ak - design.gain @ ck)).max()) for ak, ck in zip(a, c)
    )
    substeps = s.substeps or max(1, math.ceil(sample_step * max(fastest, s.rate) / STEP_SHARE))
    info |= {
        "contraction_rate_per_s": s.rate,
        "contraction_achieved_per_s": design.achieved_rate,
        "fastest_error_mode_per_s": fastest,
        "substeps": substeps,
    }

    phi_a, phi_s, mask_a, mask_s, (wa0, ws0), (phi_a2, phi_s2) = _features(
        case, trained, input_scale, sensor_scale, xs, us
    )
    gamma_a, gamma_s, ka, ks = adaptation_gains(
        model,
        design,
        xs,
        us,
        phi_a2,
        phi_s2,
        s.adaptation_rate,
        s.sensor_adaptation_rate,
    )
    info |= {
        "adaptation_rate_per_s": s.adaptation_rate,
        "sensor_adaptation_rate_per_s": s.sensor_adaptation_rate,
        "loop_gain_actuators": dict(zip(model.actuator_fault_names, ka.tolist())),
        "loop_gain_sensors": dict(zip(model.sensor_fault_names, ks.tolist())),
    }

    def mirror_map(n):
        return None if s.method == "gd" else ElasticNet(**s.elastic_net, xi=np.ones(n))

    obs = AdaptiveObserver(
        gain=design.gain,
        metric=design.metric,
        actuator_features=phi_a,
        sensor_features=phi_s,
        actuator_mask=mask_a,
        sensor_mask=mask_s,
        wa0=wa0,
        ws0=ws0,
        gamma_a=jnp.asarray(gamma_a),
        gamma_s=jnp.asarray(gamma_s),
        sigma_a=s.sigma_a,
        sigma_s=s.sigma_s,
        actuator_map=mirror_map(m),
        sensor_map=mirror_map(q),
        x_hat0=jnp.asarray(case.initial_state),
        substeps=substeps,
        warmup=s.warmup,
        dual=s.method == "md",
    )
    return CaseEstimator(case, s, decisions, obs, input_scale, sensor_scale, info, output_noise)
