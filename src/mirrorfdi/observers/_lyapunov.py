r"""The observer's Lyapunov monitor (docs/observers.md): an analysis of a run whose truth is known.

$$V(t) = \tfrac12 e^T M e + \sum_i \frac{1}{\gamma_{a,i}} D_{\psi_a}(w^*_{a,i} \,\|\, w_{a,i})
        + \sum_j \frac{1}{\gamma_{s,j}} D_{\psi_s}(w^*_{s,j} \,\|\, w_{s,j}),\qquad
e = \hat x - x,$$

with $w^*$ the best last layer in hindsight: per channel, the least-squares fit of the true
fault on the features $\phi(\hat x_k, u_k)$ over the run. The theory bounds $V$ by a
uniformly-ultimately-bounded envelope $V(0)e^{-at} + c/a$; `lyapunov_monitor` fits the
tightest such envelope to the measured $V(t)$.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import ShapeError
from ._adaptive import AdaptiveObserver
from ._runs import ObserverRun


@dataclasses.dataclass(frozen=True)
class LyapunovMonitor:
    """``V`` (N,) along the run and its parts (``state``, ``actuator``, ``sensor``), the
    hindsight weights ``wa_star``, ``ws_star``, and the envelope $V(0)e^{-at} + c/a$ with
    ``rate`` a (1/s), ``c`` and ``ultimate_bound`` c/a; ``envelope`` (N,) holds it."""

    t: np.ndarray
    V: np.ndarray
    state: np.ndarray
    actuator: np.ndarray
    sensor: np.ndarray
    wa_star: np.ndarray
    ws_star: np.ndarray
    rate: float
    c: float
    ultimate_bound: float
    envelope: np.ndarray

    def summary(self) -> dict:
        return {
            "V0": float(self.V[0]),
            "V_final": float(self.V[-1]),
            "V_max": float(self.V.max()),
            "envelope_rate_per_s": self.rate,
            "envelope_c": self.c,
            "ultimate_bound": self.ultimate_bound,
        }


def _column_divergences(mirror_map, w_star, w):
    """$D_j$ per column: psi is column-separable, so swapping one column isolates it."""

    def one(j):
        swapped = w.at[:, j].set(w_star[:, j])
        return mirror_map.bregman_divergence(swapped, w)

    return jax.vmap(one)(jnp.arange(w.shape[1]))


def fit_envelope(t, v, rates=None):
    r"""The envelope $V(0)e^{-at} + c/a \ge V(t)$ with the least mean gap to $V$, over a
    grid of rates $a$ (1/s); for each $a$ the smallest $c$ that bounds every sample."""
    t = np.asarray(t, float) - float(np.asarray(t)[0])
    v = np.asarray(v, float)
    if rates is None:
        span = max(t[-1], 1e-12)
        rates = np.logspace(np.log10(0.1 / span), np.log10(1e3 / span), 161)
    best = None
    for a in rates:
        decay = v[0] * np.exp(-a * t)
        c = a * max(float((v - decay).max()), 0.0)
        envelope = decay + c / a
        gap = float(np.mean(envelope - v))
        if best is None or gap < best[0]:
            best = (gap, float(a), c, envelope)
    _, a, c, envelope = best
    return a, c, envelope


def lyapunov_monitor(
    system, observer: AdaptiveObserver, run: ObserverRun, *, x, fa, fs
) -> LyapunovMonitor:
    """V(t) along ``run`` given the true state ``x`` (N, n) and faults ``fa`` (N, q_a),
    ``fs`` (N, q_s) at the same samples (e.g. from the simulated `Trajectory`)."""
    x, fa, fs = (jnp.asarray(a, dtype=float) for a in (x, fa, fs))
    n_samples = run.t.shape[0]
    for name, a, width in (
        ("x", x, system.n_states),
        ("fa", fa, system.n_actuator_faults),
        ("fs", fs, system.n_sensor_faults),
    ):
        if a.shape != (n_samples, width):
            raise ShapeError(f"{name} must have shape ({n_samples}, {width}), got {a.shape}.")
    # the features the estimator saw: phi(x_hat_k, u_k), with u_k recovered from the run
    phi_a, phi_s = _features(observer, run)
    wa_star = np.linalg.lstsq(np.asarray(phi_a), np.asarray(fa), rcond=None)[0]
    ws_star = np.linalg.lstsq(np.asarray(phi_s), np.asarray(fs), rcond=None)[0]
    e = run.state.x_hat - x
    state_part = 0.5 * jnp.einsum("ni,ij,nj->n", e, observer.metric, e)

    def weight_part(mirror_map, w_star, ws, gamma):
        d = jax.vmap(lambda w: _column_divergences(mirror_map, jnp.asarray(w_star), w))(ws)
        return jnp.sum(d / gamma[None, :], axis=1)

    wa, ws = observer.weights(run.state)
    act = weight_part(observer.actuator_map, wa_star, wa, observer.gamma_a)
    sen = weight_part(observer.sensor_map, ws_star, ws, observer.gamma_s)
    v = np.asarray(state_part + act + sen)
    a, c, envelope = fit_envelope(run.t, v)
    return LyapunovMonitor(
        t=np.asarray(run.t),
        V=v,
        state=np.asarray(state_part),
        actuator=np.asarray(act),
        sensor=np.asarray(sen),
        wa_star=wa_star,
        ws_star=ws_star,
        rate=a,
        c=c,
        ultimate_bound=c / a,
        envelope=envelope,
    )


def _features(observer, run):
    u = run.u
    phi_a = jax.vmap(observer.actuator_features)(run.state.x_hat, u)
    phi_s = jax.vmap(observer.sensor_features)(run.state.x_hat, u)
    return phi_a, phi_s
