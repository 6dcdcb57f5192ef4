r"""How well an observer estimated a run whose truth is known (docs/decisions.md).

Per fault channel: the RMSE of the estimate while the channel is faulty and while it is
healthy (there the estimate *is* the error, its leakage), and the peak healthy leakage
$\max |\hat f|$; for actuators with $\hat\eta$, its mean absolute error while faulty and the
first time after onset from which it stays inside a band. Per state: the estimate's RMSE.
Values are in the channel's units (the case study: N m, rad, rad/s); ``None`` where a
channel has no such time.
"""

import numpy as np
from jaxtyping import Bool, Float

from .._core.errors import ShapeError


def _rms(a):
    return float(np.sqrt(np.mean(a**2))) if a.size else None


def _peak(a):
    return float(np.abs(a).max()) if a.size else None


def _settling_time(t, error, active, band, lag=0.0):
    """Seconds from the first faulty sample until |error| stays within ``band`` while the
    fault lasts (the first fault window only, less its last ``lag`` s: a windowed estimate
    cannot see the recovery sooner), or ``None`` if it never does."""
    onset = np.flatnonzero(active)
    if not onset.size:
        return None
    k0 = onset[0]
    end = k0 + (np.argmin(active[k0:]) if not active[k0:].all() else len(active) - k0)
    end = k0 + max(int(np.searchsorted(t[k0:end], t[end - 1] - lag, side="right")), 1)
    outside = np.abs(error[k0:end]) > band
    if not outside.any():
        return 0.0
    last = np.flatnonzero(outside)[-1]
    if last == end - k0 - 1:
        return None
    return float(t[k0 + last + 1] - t[k0])


def _channels(names, truth, estimate, active):
    out = {}
    for i, name in enumerate(names):
        on = active[:, i]
        err = estimate[:, i] - truth[:, i]
        out[name] = {
            "rmse_fault": _rms(err[on]),
            "rmse_healthy": _rms(err[~on]),
            "peak_healthy_leakage": _peak(estimate[~on, i]),
            "fault_time_s": None,  # filled by the caller, which knows dt
        }
    return out


def estimation_metrics(
    t,
    *,
    fa,
    fa_hat,
    fa_active,
    fs,
    fs_hat,
    fs_active,
    x,
    x_hat,
    actuator_names,
    sensor_names,
    state_names,
    eta=None,
    eta_hat=None,
    eta_band: float = 0.05,
    eta_lag: float = 0.0,
) -> dict:
    """Metrics as a JSON-ready dict ``{"actuators": {name: {...}}, "sensors": {...},
    "states": {name: {"rmse": ...}}}``; arrays (N, channels), ``*_active`` boolean.
    ``eta_lag`` (s, e.g. the effectiveness window) is left out at the end of a fault window
    when timing the entry into the ``eta_band``."""
    t = np.asarray(t, dtype=float)
    arrays = {
        "fa": fa,
        "fa_hat": fa_hat,
        "fa_active": fa_active,
        "fs": fs,
        "fs_hat": fs_hat,
        "fs_active": fs_active,
        "x": x,
        "x_hat": x_hat,
    }
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in arrays.items():
        if v.ndim != 2 or v.shape[0] != t.shape[0]:
            raise ShapeError(f"{k} must have shape ({t.shape[0]}, channels), got {v.shape}.")
    for a, b in (
        ("fa", "fa_hat"),
        ("fa", "fa_active"),
        ("fs", "fs_hat"),
        ("fs", "fs_active"),
        ("x", "x_hat"),
    ):
        if arrays[a].shape != arrays[b].shape:
            raise ShapeError(f"{a} {arrays[a].shape} and {b} {arrays[b].shape} must match.")
    dt = float(np.mean(np.diff(t))) if len(t) > 1 else 0.0
    fa_active, fs_active = arrays["fa_active"].astype(bool), arrays["fs_active"].astype(bool)
    actuators = _channels(actuator_names, arrays["fa"], arrays["fa_hat"], fa_active)
    sensors = _channels(sensor_names, arrays["fs"], arrays["fs_hat"], fs_active)
    for group, active in ((actuators, fa_active), (sensors, fs_active)):
        for i, m in enumerate(group.values()):
            m["fault_time_s"] = float(active[:, i].sum() * dt)
    if eta is not None and eta_hat is not None:
        eta, eta_hat = np.asarray(eta, float), np.asarray(eta_hat, float)
        for i, m in enumerate(actuators.values()):
            on = fa_active[:, i]
            err = eta_hat[:, i] - eta[:, i]
            m["eta_mean_abs_error_fault"] = float(np.abs(err[on]).mean()) if on.any() else None
            m["eta_peak_abs_error_healthy"] = _peak(err[~on])
            m[f"eta_time_to_band_{eta_band:g}_s"] = _settling_time(t, err, on, eta_band, eta_lag)
    err = arrays["x_hat"] - arrays["x"]
    states = {name: {"rmse": _rms(err[:, i])} for i, name in enumerate(state_names)}
    return {"actuators": actuators, "sensors": sensors, "states": states}


def worst_interval(
    t: Float[np.ndarray, " N"], squared_error: Float[np.ndarray, " N"], width: float
) -> tuple[float, float, Bool[np.ndarray, " N"]]:
    r"""Where an error concentrates: the start $t_a$ (s) of the interval
    $[t_a, t_a + \text{width})$ that holds the largest share of $\sum_k e_k^2$, that share
    (0 to 1; 0 for an error that is zero throughout), and which samples lie in it.

    ``squared_error`` (N,) is per sample, on the uniform grid ``t`` (N,). An RMSE dominated
    by one transient reads very differently from one spread over the run; this tells them
    apart.
    """
    t, e2 = np.asarray(t, dtype=float), np.asarray(squared_error, dtype=float)
    if t.ndim != 1 or e2.shape != t.shape or t.size < 2:
        raise ShapeError(
            f"expected t and squared_error of the same shape (N,), N >= 2; got {t.shape}, "
            f"{e2.shape}."
        )
    if not np.all(np.diff(t) > 0):
        raise ValueError("t must be increasing.")
    if not width > 0:
        raise ValueError(f"width must be positive (s), got {width!r}.")
    if np.any(e2 < 0) or not np.all(np.isfinite(e2)):
        raise ValueError("squared_error must be finite and non-negative.")
    total = e2.sum()
    # samples k with t_a <= t_k < t_a + width, for every start t_a on the grid (a sample
    # within a millionth of a step of the end is the end: grid times carry rounding)
    stop = np.searchsorted(t, t + width - 1e-6 * (t[1] - t[0]), side="left")
    c = np.concatenate([[0.0], np.cumsum(e2)])
    held = c[stop] - c[np.arange(t.size)]
    k = int(np.argmax(held))
    inside = np.zeros(t.size, dtype=bool)
    inside[k : stop[k]] = True
    return float(t[k]), float(held[k] / total) if total > 0 else 0.0, inside
