r"""Isolation by fault hypotheses: the fewest faulty channels that explain the outputs.

An estimator that adapts every channel at once is asked more than the outputs can answer
when faults outnumber what the outputs tell apart: with $p$ outputs, $n$ states and $c$
constant faults, a steady state gives $2n$ equations ($\dot x = 0$, $y = h(x) + E f_s$)
for $n + c$ unknowns, and every estimator trades the faults off along what the data
leave free (the three-tank benchmark: $p = n = 3$, $c = 5$). Diagnosis under the
hypothesis that at most $K$ channels are faulty is better posed: each hypothesis $H$ (a
set of at most $K$ channels) gets its own estimator in which only the channels of $H$
adapt, and its whitened residual over a trailing window $T$,

$$J_H(t) = \frac{1}{N_T}\sum_{t - T < t_k \le t}\ \sum_i \big(r_{H,i}(t_k)/\sigma_i\big)^2$$

($\sigma_i$ the output noise std, $N_T$ samples), says whether $H$ explains the data: on
fault-free data every $J_H$ stays near $p$, and a hypothesis that leaves out a faulty
channel keeps a residual the others do not. $J_H \le \tau$ is a *fit*, with $\tau$
calibrated like every threshold: the margin times the quantile of the fault-free records'
dwell-held peaks of $J_\emptyset$, never below the number of outputs; so is
$J_H \le s\,J_\emptyset$ (``fit_share`` $s$, 1e-3 by default), a hypothesis that explains
all but a thousandth of what no fault leaves (a large fault whose weights converge slowly).

The diagnosis at $t$ follows consistency-based diagnosis (Reiter's minimal diagnoses):
the hypotheses that fit with the fewest channels are the *minimal diagnoses*; a channel is
isolated when it is in every one of them, so that two equally small explanations isolate
only what they share; where nothing fits (the window still holds a fault's onset) only
the channels isolated over the whole window before stay isolated. Each channel's alarm is
that, held for the dwell; its size is the estimate of the best-fitting minimal diagnosis.
"""

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import ShapeError

#: More hypotheses than this are refused before any work: each is a whole estimator run.
MAX_HYPOTHESES = 256
#: A filter's process noise and prior on a channel outside the hypothesis, as a share of
#: its own: zero would leave the UKF's sigma points a singular covariance to factor.
FROZEN_SHARE = 1e-12


def fault_hypotheses(n_channels: int, max_faults: int) -> tuple[tuple[int, ...], ...]:
    """Every set of at most ``max_faults`` of ``n_channels`` channels, the empty set
    first, then by size and in lexical order."""
    if isinstance(max_faults, bool) or not isinstance(max_faults, int) or max_faults < 1:
        raise ValueError(f"max_faults must be a whole number >= 1, got {max_faults!r}.")
    k = min(max_faults, n_channels)
    count = sum(math.comb(n_channels, size) for size in range(k + 1))
    if count > MAX_HYPOTHESES:
        raise ValueError(
            f"at most {max_faults} faulty channels of {n_channels} make {count} hypotheses, "
            f"each a whole estimator run; lower [decisions] max_faults (at most "
            f"{MAX_HYPOTHESES} hypotheses)."
        )
    return tuple(
        h for size in range(k + 1) for h in itertools.combinations(range(n_channels), size)
    )


def _where_free(observer):
    """The arrays of ``observer`` that a hypothesis sets (`_free`)."""
    if hasattr(observer, "gamma_a"):
        return observer.gamma_a, observer.gamma_s
    return observer.q, observer.P0


def _free(observer, on: np.ndarray, n_sensors: int, sensor_speedup: float):
    """The values of `_where_free` that let only the channels ``on`` (c,) adapt, the
    sensor channels ``sensor_speedup`` times faster: an adaptive observer's gains, a
    filter's process noise (and prior) on the fault states."""
    m = on.shape[0] - n_sensors
    if hasattr(observer, "gamma_a"):
        ga = np.asarray(observer.gamma_a) * on[:m]
        gs = np.asarray(observer.gamma_s) * sensor_speedup * on[m:]
        return ga, gs
    n_states = observer.q.shape[0] - on.shape[0]
    keep = np.concatenate([np.ones(n_states), on])
    frozen = np.where(keep > 0, 1.0, FROZEN_SHARE)
    faster = np.concatenate([np.ones(n_states + m), np.full(n_sensors, sensor_speedup)])
    q, p0 = np.asarray(observer.q), np.asarray(observer.P0)
    return q * frozen * faster, p0 * frozen


def restricted_observers(observer, hypotheses, n_sensors: int, n_channels: int, sensor_speedup=1.0):
    """The values of `_where_free` for each hypothesis, stacked along a leading axis."""
    values = []
    for h in hypotheses:
        on = np.zeros(n_channels)
        on[list(h)] = 1.0
        values.append(_free(observer, on, n_sensors, sensor_speedup))
    return tuple(jnp.asarray(np.stack([v[i] for v in values])) for i in range(len(values[0])))


@eqx.filter_jit
def _hypothesis_residuals(system, observer, stacked, t, y, u, h):
    # one program for every hypothesis: the free arrays are data (a lambda passed in
    # would be a new static argument, and a new compilation, on every call)
    from ..observers._runs import _along, _offline

    def one(values):
        obs = eqx.tree_at(_where_free, observer, values)
        states = _offline(system, obs, t, y, u, h, 1)
        run = _along(system, obs, t, states, y, u, jnp.zeros(t.shape, dtype=bool))
        return run.r, run.fa_hat, run.fs_hat

    return jax.vmap(one)(stacked)


def fit_statistic(
    t: np.ndarray, r: np.ndarray, noise_std: np.ndarray, window_s: float
) -> np.ndarray:
    r"""$J(t_k)$ of the module docstring for residuals ``r`` (H, N, p), output noise stds
    ``noise_std`` (p,) and the trailing window ``window_s`` (s); (H, N). Before a whole
    window has passed the mean is over the samples there are."""
    r = np.asarray(r, dtype=float)
    if r.ndim != 3 or r.shape[1] != len(t):
        raise ShapeError(f"residuals must have shape (H, {len(t)}, p), got {r.shape}.")
    z = np.sum((r / np.asarray(noise_std, dtype=float)) ** 2, axis=2)
    c = np.concatenate([np.zeros((z.shape[0], 1)), np.cumsum(z, axis=1)], axis=1)
    step = float(t[1] - t[0])
    n = max(1, int(round(window_s / step)))
    k = np.arange(1, len(t) + 1)
    lo = np.maximum(k - n, 0)
    return (c[:, k] - c[:, lo]) / (k - lo)


def minimal_diagnoses(
    fit: np.ndarray,
    hypotheses,
    n_channels: int,
    tau: float,
    share: float = 0.0,
    confirmed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    r"""From the fit statistics ``fit`` (H, N) of ``hypotheses`` (the empty one first) and
    the threshold ``tau``, a hypothesis fitting where $J_H \le \max(\tau, s J_\emptyset)$
    (``share`` $s$: what it leaves of the no-fault residual): which channels are isolated
    at each sample (N, c: those in every fitting hypothesis of the fewest channels) and
    the best-fitting of those hypotheses
    (N,; 0 where the empty one fits, -1 where none does). Where none fits, the channels
    isolated for ``confirmed`` samples in a row before stay isolated, and no other: a
    fault's isolation does not lapse while another's onset is being explained. On the
    three-tank's tuning records (benchmarks/threetank_hypotheses.py) holding channels
    confirmed over one fit window cut the alarm onsets from 52 to 33 (14 faults) with the
    same isolations and delays; holding every channel, confirmed or not, kept wrong ones
    for 100 to 550 s in 6 of the 7 records (against 1 without), since a hypothesis that
    fits briefly at a fault's onset was then held until the window had passed it."""
    fit = np.asarray(fit, dtype=float)
    sizes = np.array([len(h) for h in hypotheses])
    if sizes[0] != 0:
        raise ValueError("the first hypothesis must be the empty one (no fault).")
    member = np.zeros((len(hypotheses), n_channels), dtype=bool)
    for i, h in enumerate(hypotheses):
        member[i, list(h)] = True
    fits = fit <= np.maximum(tau, share * fit[0])[None, :]  # (H, N)
    none = sizes.max() + 1
    fewest = np.where(fits, sizes[:, None], none).min(axis=0)  # (N,)
    minimal = fits & (sizes[:, None] == fewest[None, :])
    isolated = np.ones((fit.shape[1], n_channels), dtype=bool)
    for i in range(len(hypotheses)):
        isolated &= np.where(minimal[i][:, None], member[i][None, :], True)
    explained = fewest < none
    best = np.where(explained, np.where(minimal, fit, np.inf).argmin(axis=0), -1)
    isolated &= (explained & (fewest > 0))[:, None]
    return (_hold_confirmed(isolated, explained, confirmed) if confirmed else isolated), best


def _hold_confirmed(isolated: np.ndarray, explained: np.ndarray, confirmed: int) -> np.ndarray:
    """Over each stretch where no hypothesis fits, keep the channels that were isolated
    for at least ``confirmed`` samples in a row up to its start."""
    out = isolated.copy()
    streak = np.zeros(isolated.shape[1], dtype=int)
    held = np.zeros(isolated.shape[1], dtype=bool)
    for k in range(len(explained)):
        if explained[k]:
            streak = np.where(isolated[k], streak + 1, 0)
            held = streak >= confirmed
        else:
            out[k] = held
    return out


def sensor_speedup(est) -> float:
    """How much faster a hypothesis's sensor channels adapt than the all-channel
    estimator's: as fast as its actuator channels. The all-channel estimator adapts its
    sensors slowly because every channel competes for what a state offset can explain
    (`mirrorfdi.diagnosis._settings.SENSOR_RATE_RATIO`); a hypothesis of a few channels
    does not ask that of the data. On the three-tank's tuning records
    (benchmarks/threetank_hypotheses.py) the slow rate isolated none of the 7 sensor
    biases, the equal one all 7."""
    s = est.settings
    return s.adaptation_rate / s.sensor_adaptation_rate


def observe_hypotheses(est, t, y, u, hypotheses, *, sensor_speedup: float = 1.0) -> dict:
    """Every hypothesis's estimator (``est`` with only its channels free) on one record
    (t (N,) s, y (N, p), u (N, m), in the model's units): ``r``, ``fa_hat``, ``fs_hat``
    and ``eta_hat``, each with a leading hypothesis axis (H, N, .). Missing rows are held,
    as `mirrorfdi.observers.observe_telemetry` holds them."""
    from ..observers._runs import _check_telemetry, _hold_last

    model = est.case.model
    # the observer sub-steps each sample itself (as `CaseEstimator.observe` runs it)
    t, y, u, missing, delta = _check_telemetry(model, t, y, u, 1)
    y, u = _hold_last(y, missing), _hold_last(u, missing)
    obs = eqx.tree_at(lambda o: o.x_hat0, est.observer, jnp.asarray(est.initial_state(y[0])))
    n_channels = model.n_actuator_faults + model.n_sensor_faults
    stacked = restricted_observers(
        obs, hypotheses, model.n_sensor_faults, n_channels, sensor_speedup
    )
    r, fa_hat, fs_hat = (
        np.asarray(a)
        for a in _hypothesis_residuals(model, obs, stacked, *map(jnp.asarray, (t, y, u, delta)))
    )
    eta_hat = np.stack([est.effectiveness(t, u, fa) for fa in fa_hat])
    return {"t": t, "r": r, "fa_hat": fa_hat, "fs_hat": fs_hat, "eta_hat": eta_hat}


def isolate(est, t, y, u, tau: float, fallback: np.ndarray) -> dict:
    """Isolation by hypotheses (module docstring) on one record, with the fit threshold
    ``tau``: ``hypotheses``, their ``fit`` (H, N), the ``isolated`` channels (N, c), the
    ``best`` hypothesis (N,; -1 for none) and each channel's ``estimate`` (N, c: eta_hat,
    then fs_hat) in the best hypothesis, ``fallback`` (N, c) where there is none."""
    model, d = est.case.model, est.decisions
    c = model.n_actuator_faults + model.n_sensor_faults
    hypotheses = fault_hypotheses(c, d.max_faults)
    runs = observe_hypotheses(est, t, y, u, hypotheses, sensor_speedup=sensor_speedup(est))
    fit = fit_statistic(runs["t"], runs["r"], est.output_noise, d.fit_window_s)
    confirmed = max(1, round(d.fit_window_s / float(runs["t"][1] - runs["t"][0])))
    isolated, best = minimal_diagnoses(fit, hypotheses, c, tau, d.fit_share, confirmed)
    estimates = np.concatenate([runs["eta_hat"], runs["fs_hat"]], axis=2)  # (H, N, c)
    chosen = estimates[np.maximum(best, 0), np.arange(len(best))]
    estimate = np.where((best >= 0)[:, None], chosen, fallback)
    return {
        "hypotheses": hypotheses,
        "fit": fit,
        "isolated": isolated,
        "best": best,
        "estimate": estimate,
    }
