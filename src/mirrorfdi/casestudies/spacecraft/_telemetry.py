r"""Spacecraft telemetry: what an operator receives, and what can be read off it.

Columns (CSV, Parquet) and arrays (npz) are those of `mirrorfdi.observers.read_telemetry`
for the model, plus the optional wheel speeds: ``wheel_speed_1`` .. ``wheel_speed_4``
(rad/s, wheel $i$'s spin about $+a_i$ relative to the body, what its tachometer reads), or
an array ``wheel_speed`` (N, 4) in an npz. The simulator's ``trajectory.npz`` of a plant
with wheel momentum is read as is: its wheel states (``x[:, 6:10]``) are the speeds.

From the file alone this module estimates what the calibration must match: the noise of
each output group (`noise_level`) and the control loop's period (`control_period`); from
the wheel speeds, the torque each wheel delivered (`delivered_torque`) and its
effectiveness by that balance (`wheel_speed_effectiveness`, `wheel_torque_balance`).
"""

import dataclasses
import math
from pathlib import Path

import numpy as np

#: The optional signals of spacecraft telemetry, name and width.
WHEEL_SPEED = "wheel_speed"
SIGNALS = {WHEEL_SPEED: 4}
#: rad/s: no reaction wheel spins faster than about 10 000 rpm; faster readings are rpm.
MAX_WHEEL_SPEED = 10_000 * 2 * math.pi / 60


def rpm(speed):
    """rad/s to revolutions per minute."""
    return np.asarray(speed) * 60.0 / (2.0 * math.pi)


def read(path: Path, system):
    """`read_telemetry` with the wheel speeds (``telemetry.signals["wheel_speed"]``, absent
    when the file has none), checked for their units."""
    from ...observers import read_telemetry

    tel = read_telemetry(path, system, signals=SIGNALS)
    speeds = tel.signals.get(WHEEL_SPEED)
    if speeds is None and tel.truth is not None and tel.truth["x"].shape[1:] == (10,):
        # the simulator's trajectory.npz of the plant with wheel momentum: its wheel states
        # are the tachometers' readings
        speeds = tel.truth["x"][:, 6:10]
        tel = dataclasses.replace(tel, signals={**tel.signals, WHEEL_SPEED: speeds})
    if speeds is not None and np.nanmax(np.abs(speeds)) > MAX_WHEEL_SPEED:
        k = int(np.nanargmax(np.abs(speeds).max(axis=1)))
        raise ValueError(
            f"telemetry {path}: a wheel speed of {np.nanmax(np.abs(speeds)):.6g} at t = "
            f"{tel.t[k]:.6g} s is beyond {MAX_WHEEL_SPEED:.0f} rad/s (10 000 rpm); the wheel "
            "speeds must be in rad/s (rpm?)."
        )
    return tel


def noise_level(y: np.ndarray, groups=((0, 1, 2), (3, 4, 5))) -> tuple[float, ...]:
    r"""The white-noise std of each group of outputs, from the file alone.

    For samples $s_k + v_k$ of a smooth signal with white noise of std $\sigma$, the second
    difference is $s''\Delta^2 + (v_{k+1} - 2v_k + v_{k-1})$, of std $\sqrt6\,\sigma$ once
    $s''\Delta^2 \ll \sigma$ (1e-6 rad against 2.4e-4 for the case study at 100 Hz and
    1e-4 rad of noise). The scale is the median absolute second difference over 0.6745
    (the MAD of a normal law), so that steps, spikes and the held rows of missing samples do
    not count; each group's value is the median of its channels' (``y`` (N, p), NaN rows
    ignored). Noise-free data give 0 up to rounding. A closed loop that answers the noise
    moves the body with it, which adds to the estimate of a rate: on the case study at 100
    Hz control with 1e-4 rad/s of noise, 1.18e-4 on the roll rate and 1.05e-4 to 1.07e-4 on
    the others (1e-4 +- 2 % on the attitude).
    """
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y).all(axis=1)]
    if len(y) < 3:
        return tuple(0.0 for _ in groups)
    d2 = y[2:] - 2.0 * y[1:-1] + y[:-2]
    per_channel = np.median(np.abs(d2), axis=0) / 0.6745 / math.sqrt(6.0)
    return tuple(float(np.median(per_channel[list(g)])) for g in groups)


def control_period(u: np.ndarray) -> tuple[int, float]:
    """The control loop's period in samples, and the share of command changes that fit it.

    A loop slower than the telemetry holds its command over several samples: the period is
    the median number of samples between changes of the command (of any wheel). A command
    that changes at every sample gives 1 (the loop is at least as fast as the telemetry; a
    faster one cannot be seen from it); one that never changes gives 1 with share 0.
    """
    u = np.asarray(u, dtype=float)
    changed = np.flatnonzero((np.diff(u, axis=0) != 0).any(axis=1)) + 1
    if len(changed) < 2:
        return 1, 0.0
    gaps = np.diff(changed)
    period = max(1, int(np.median(gaps)))
    return period, float(np.mean(gaps % period == 0))


def operator_telemetry(
    system, trajectory, every: int, *, wheel_speed_noise: float = 0.0, seed: int = 0
) -> tuple[dict, dict]:
    """The telemetry an operator receives from a simulated run, every ``every``-th sample:
    the columns of `read_telemetry` (t, outputs, commanded inputs ``u_...``, and the wheel
    speeds when the plant has them, with white noise of std ``wheel_speed_noise`` rad/s
    drawn from ``seed``), and the truth at the same samples (t, eta, fa, fs, x)."""
    from ...observers import signal_columns, telemetry_columns

    a = trajectory.arrays()
    pick = slice(None, None, every)
    outputs, inputs = telemetry_columns(system)
    columns = {"t": a["t"][pick]}
    columns |= {c: a["y"][pick, i] for i, c in enumerate(outputs)}
    columns |= {c: a["u_cmd"][pick, i] for i, c in enumerate(inputs)}
    if system.wheel_momentum:
        speeds = a["x"][pick, 6:10]
        if wheel_speed_noise:
            rng = np.random.default_rng(seed)
            speeds = speeds + wheel_speed_noise * rng.standard_normal(speeds.shape)
        columns |= {c: speeds[:, i] for i, c in enumerate(signal_columns(WHEEL_SPEED, 4))}
    truth = {k: a[k][pick] for k in ("t", "eta", "fa", "fs", "x")}
    return columns, truth


def delivered_torque(system, t: np.ndarray, y: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    r"""The torque (N m) each wheel delivered to the body over each sample interval, read
    off its tachometer: (N, 4), row $k$ the interval from $t_k$ (the last row repeats the
    one before).

    Wheel $i$'s spin obeys $J_w(\dot\Omega_i + a_i^T\dot\omega) = -\tau_i$, $\tau_i$ the
    torque it delivers along $+a_i$: whatever its motor, its friction or a fault do, its
    axial momentum changes by that alone. Over $[t_k, t_{k+1})$,
    $\tau_i = -J_w(\Delta\Omega_i + a_i^T\Delta\omega)/\Delta$ with $\omega = B(\theta)
    \dot\theta$ from the measured attitude and rates (``y`` (N, 6)): exact for a torque
    held over the interval (a zero-order hold at the telemetry's rate or slower), its mean
    otherwise. The body's inertia does not enter; the wheels' does, and their axes only
    through the small $a_i^T\Delta\omega$.
    """
    import jax

    y, speeds = np.asarray(y, dtype=float), np.asarray(speeds, dtype=float)
    omega = np.asarray(jax.vmap(system.body_rates)(y[:, :6]))
    spin = np.diff(speeds, axis=0) + np.diff(omega, axis=0) @ np.asarray(system.axes)
    torque = -float(system.wheel_inertia) * spin / np.diff(np.asarray(t, dtype=float))[:, None]
    return np.vstack([torque, torque[-1:]])


def torque_balance_scatter(system, t, y, u, speeds, rate_noise: float) -> dict:
    r"""How far the torque each wheel delivered (`delivered_torque`) strays from its command
    sample by sample, against what the rates' noise explains.

    With the loop at the telemetry's rate (the command held over each interval) a healthy
    wheel delivers its command, and $\tau - u$ is the noise of $J_w a_i^T\Delta\omega/\Delta$
    alone, of std ``predicted`` $= J_w\sqrt2\,\sigma_\omega/\Delta$. A faster loop (the
    command changing within an interval) or noisy tachometers add to it. ``scatter`` is the
    least over the wheels of the robust std of $\tau - u$ (the MAD over 0.6745: a fault
    adds to its own wheel's only, and only part of the time), ``excess`` its part beyond
    ``predicted`` (N m), and ``lag1`` the correlation of that wheel's $\tau - u$ with its
    next sample: white noise $v$ on a tachometer enters as $J_w(v_{k+1} - v_k)/\Delta$, of
    lag-one correlation -1/2, while a command that changes within the interval gives
    nearly independent samples."""
    torque = delivered_torque(system, t, y, speeds)[:-1]
    residual = torque - np.asarray(u, dtype=float)[:-1]
    residual = residual[np.isfinite(residual).all(axis=1)]
    if len(residual) < 3:
        return {"scatter": 0.0, "predicted": 0.0, "excess": 0.0, "lag1": 0.0}
    centred = residual - np.median(residual, axis=0)
    per_wheel = np.median(np.abs(centred), axis=0) / 0.6745
    j = int(np.argmin(per_wheel))
    scatter = float(per_wheel[j])
    step = float(np.median(np.diff(t)))
    predicted = float(system.wheel_inertia) * math.sqrt(2.0) * rate_noise / step
    e = residual[:, j] - residual[:, j].mean()
    lag1 = float(np.dot(e[1:], e[:-1]) / np.dot(e, e)) if np.dot(e, e) > 0 else 0.0
    return {
        "scatter": scatter,
        "predicted": predicted,
        "excess": math.sqrt(max(scatter**2 - predicted**2, 0.0)),
        "lag1": lag1,
    }


def wheel_speed_effectiveness(model, t, y, u, speeds):
    """eta_hat of each wheel from the torque its tachometer says it delivered
    (`delivered_torque`), by the same windowed ratio as the observer's (`ETA_SETTINGS`),
    and that torque's difference from the command, fa (N, 4). An interval that starts or
    ends on a missing row tells nothing and is left out of the ratio."""
    from ...decisions import effectiveness
    from ._reproduce import ETA_SETTINGS

    torque = delivered_torque(model, t, y, speeds)
    complete = np.isfinite(y).all(axis=1) & np.isfinite(u).all(axis=1)
    complete &= np.isfinite(speeds).all(axis=1)
    valid = (complete & np.append(complete[1:], complete[-1]))[:, None]
    fa = np.where(valid, torque - np.nan_to_num(u), 0.0)
    eta = effectiveness(t, np.where(valid, u, 0.0), fa, **ETA_SETTINGS)
    return eta, fa


def wheel_torque_balance(t, eta_hat, excitation) -> float:
    """How well the wheels' torque balance holds on a file: the largest over the wheels of
    the median eta_hat from the tachometers (delivered over commanded torque, with the
    model's J_w) where the wheel's torque RMS is at the excitation gate or above, one sample
    a second. A fault lowers its own wheel's median, so the healthiest wheel's is 1 when the
    model's wheel inertia is the file's, J_w(model) / J_w(file) otherwise, and NaN when no
    wheel reached the gate."""
    from ._reproduce import ETA_SETTINGS

    step = max(1, round(1.0 / float(t[1] - t[0])))
    medians = []
    for j in range(eta_hat.shape[1]):
        used = (excitation[::step, j] >= ETA_SETTINGS["min_excitation"]) & np.isfinite(
            eta_hat[::step, j]
        )
        if used.any():
            medians.append(float(np.median(eta_hat[::step, j][used])))
    return max(medians) if medians else float("nan")
