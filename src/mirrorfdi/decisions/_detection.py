r"""Detection and isolation from fault estimates.

Each channel has a non-negative *statistic* $s(t)$ that is zero when the channel is healthy
and estimated exactly: $|1 - \hat\eta_i|$ for an actuator, $|\hat f_{s,j}|$ for a sensor.
The channel goes into alarm when $s > \tau$ for a dwell time $T_d$ (every sample of a trailing
window of $T_d$ seconds above the threshold), and clears when $s \le \tau$ for a clearing
time $T_c$. Alarms are armed from ``arm_after`` seconds on, so that the observer's own start
transient is not reported as a fault. *Isolation* at a sample is the set of channels in alarm.

Thresholds are calibrated on fault-free runs: with dwell $T_d$, a run raises a false alarm
exactly when the trailing-window minimum
$m(t) = \min_{t - T_d \le t' \le t} s(t')$ exceeds $\tau$ somewhere, so $\tau$ is a quantile
of the per-run peaks of $m$ (times a safety margin). A false-alarm rate $\alpha$ per run can
only be checked with at least $1/\alpha$ calibration runs; with fewer, the quantile is the
largest peak seen, and the `Calibration` says so.
"""

import dataclasses
import math

import numpy as np
from jaxtyping import Bool, Float

from .._core.errors import ShapeError


def _dwell_samples(t: np.ndarray, seconds: float, name: str) -> int:
    if not seconds >= 0:
        raise ValueError(f"{name} must be >= 0 s, got {seconds!r}.")
    dt = (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else 1.0
    return max(int(round(seconds / dt)), 0) + 1


def _check(t, statistic):
    t, statistic = np.asarray(t, dtype=float), np.asarray(statistic, dtype=float)
    if t.ndim != 1 or statistic.ndim != 2 or statistic.shape[0] != t.shape[0]:
        raise ShapeError(
            f"expected t (N,) and a statistic (N, channels); got {t.shape} and {statistic.shape}."
        )
    if np.isnan(statistic).any():
        raise ValueError("the detection statistic holds NaN: the estimates it came from diverged.")
    return t, statistic


def trailing_minimum(statistic: Float[np.ndarray, "N c"], n: int) -> Float[np.ndarray, "N c"]:
    """min over the last ``n`` samples (fewer at the start) of each column."""
    # imported here: scipy.ndimage takes 0.3 to 0.4 s to import, most of what importing
    # this package costs, and a process that makes no decision should not pay it
    from scipy.ndimage import minimum_filter1d

    return minimum_filter1d(statistic, size=n, axis=0, mode="nearest", origin=(n - 1) // 2)


def _runs_at_least(flag: np.ndarray, n: int) -> np.ndarray:
    """True where ``flag`` has held for the last ``n`` samples (inclusive)."""
    count = np.zeros(flag.shape, dtype=int)
    run = np.zeros(flag.shape[1], dtype=int)
    for k in range(len(flag)):
        run = np.where(flag[k], run + 1, 0)
        count[k] = run
    return count >= n


@dataclasses.dataclass(frozen=True)
class Event:
    """One alarm: ``channel`` raised at ``detected_at`` (s) and cleared at ``cleared_at`` (s;
    ``None`` while still on at the end), with the channel's estimated ``size`` over the
    alarm's samples above the threshold (the median effectiveness for an actuator, the
    estimate of largest magnitude for a sensor, in the channel's unit)."""

    channel: str
    kind: str
    detected_at: float
    cleared_at: float | None
    size: float

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Detection:
    """Alarms (N, c) over the run, the channel names, and the event list in time order."""

    t: Float[np.ndarray, " N"]
    alarm: Bool[np.ndarray, "N c"]
    channels: tuple[str, ...]
    events: tuple[Event, ...]

    def isolated(self, k: int) -> tuple[str, ...]:
        """The channels in alarm at sample ``k``: the isolation decision."""
        return tuple(c for c, on in zip(self.channels, self.alarm[k]) if on)

    def first_alarm_s(self) -> float | None:
        on = np.flatnonzero(self.alarm.any(axis=1))
        return float(self.t[on[0]]) if on.size else None


def detect(
    t: Float[np.ndarray, " N"],
    statistic: Float[np.ndarray, "N c"],
    threshold: Float[np.ndarray, " c"],
    *,
    dwell: float,
    clear_after: float | None = None,
    arm_after: float = 0.0,
    channels: tuple[str, ...],
    kinds: tuple[str, ...] | None = None,
    estimate: Float[np.ndarray, "N c"] | None = None,
) -> Detection:
    r"""Alarms by threshold and dwell (``dwell``, ``clear_after`` in s; ``clear_after``
    defaults to ``dwell``). ``estimate`` gives each event's size (default: the statistic):
    for a channel of kind ``"actuator"`` the median over the alarm's samples above the
    threshold (not the clearing tail), otherwise the value of largest magnitude."""
    t, statistic = _check(t, statistic)
    c = statistic.shape[1]
    threshold = np.broadcast_to(np.asarray(threshold, dtype=float), (c,))
    if len(channels) != c:
        raise ShapeError(f"{len(channels)} channel names for a statistic of {c} channels.")
    kinds = ("sensor",) * c if kinds is None else kinds
    estimate = statistic if estimate is None else np.asarray(estimate, dtype=float)
    if estimate.shape != statistic.shape:
        raise ShapeError(f"estimate {estimate.shape} must match the statistic {statistic.shape}.")
    n_on = _dwell_samples(t, dwell, "dwell")
    n_off = _dwell_samples(t, dwell if clear_after is None else clear_after, "clear_after")
    armed = t >= arm_after
    above = (statistic > threshold) & armed[:, None]
    rise = _runs_at_least(above, n_on)
    fall = _runs_at_least(~above, n_off)
    alarm = np.zeros_like(above)
    events = []
    for j in range(c):
        on, start = False, 0
        for k in range(len(t)):
            if not on and rise[k, j]:
                on, start = True, k
            elif on and fall[k, j]:
                on = False
                events.append(_event(t, j, start, k, channels, kinds, estimate, above))
            alarm[k, j] = on
        if on:
            events.append(_event(t, j, start, None, channels, kinds, estimate, above))
    events.sort(key=lambda e: (e.detected_at, e.channel))
    return Detection(t=t, alarm=alarm, channels=tuple(channels), events=tuple(events))


def _event(t, j, start, stop, channels, kinds, estimate, above):
    # sized over the samples above the threshold: not the clearing tail, which by
    # construction lies inside the band
    span = slice(start, len(t) if stop is None else stop)
    during = estimate[span, j][above[span, j]]
    if kinds[j] == "actuator":
        size = float(np.median(during))
    else:
        size = float(during[np.argmax(np.abs(during))])
    return Event(
        channel=channels[j],
        kind=kinds[j],
        detected_at=float(t[start]),
        cleared_at=None if stop is None else float(t[stop]),
        size=size,
    )


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Thresholds from fault-free runs: ``threshold`` (c,) = max(``margin`` x the
    (1 - rate) quantile of ``peaks`` (runs, c), ``floor``)."""

    threshold: Float[np.ndarray, " c"]
    peaks: Float[np.ndarray, "R c"]
    false_alarm_rate: float
    margin: float
    floor: Float[np.ndarray, " c"]
    dwell: float
    arm_after: float

    @property
    def n_runs(self) -> int:
        return int(self.peaks.shape[0])

    @property
    def resolvable(self) -> bool:
        """Whether the runs can tell the target rate apart (at least 1/rate of them)."""
        return self.n_runs >= math.ceil(1.0 / self.false_alarm_rate)

    def to_json(self, channels: tuple[str, ...]) -> dict:
        return {
            "threshold": dict(zip(channels, self.threshold.tolist())),
            "fault_free_peak_max": dict(zip(channels, self.peaks.max(axis=0).tolist())),
            "n_runs": self.n_runs,
            "target_false_alarm_rate_per_run": self.false_alarm_rate,
            "rate_resolvable_with_these_runs": self.resolvable,
            "margin": self.margin,
            "floor": dict(zip(channels, self.floor.tolist())),
            "dwell_s": self.dwell,
            "arm_after_s": self.arm_after,
        }


def calibrate_thresholds(
    t: Float[np.ndarray, " N"],
    statistics: Float[np.ndarray, "R N c"],
    *,
    dwell: float,
    false_alarm_rate: float = 0.01,
    margin: float = 1.2,
    floor: Float[np.ndarray, " c"] | float = 0.0,
    arm_after: float = 0.0,
) -> Calibration:
    """Per-channel thresholds for a target per-run false-alarm rate from ``statistics`` of R
    fault-free runs sampled at ``t``."""
    statistics = np.asarray(statistics, dtype=float)
    if statistics.ndim != 3 or statistics.shape[0] < 1:
        raise ShapeError(f"expected statistics of shape (runs, N, c), got {statistics.shape}.")
    peaks = np.asarray([dwell_peaks(t, s, dwell=dwell, arm_after=arm_after) for s in statistics])
    return thresholds_from_peaks(
        peaks,
        false_alarm_rate=false_alarm_rate,
        margin=margin,
        floor=floor,
        dwell=dwell,
        arm_after=arm_after,
    )


def dwell_peaks(
    t: Float[np.ndarray, " N"], statistic: Float[np.ndarray, "N c"], *, dwell: float, arm_after=0.0
) -> Float[np.ndarray, " c"]:
    """The largest value each channel's statistic holds for ``dwell`` seconds once armed: the
    lowest threshold that this run would not have crossed."""
    t, statistic = _check(t, statistic)
    armed = t >= arm_after
    if not armed.any():
        raise ValueError(f"arm_after = {arm_after} s is past the end of the runs ({t[-1]} s).")
    n = _dwell_samples(t, dwell, "dwell")
    return trailing_minimum(np.where(armed[:, None], statistic, 0.0), n).max(axis=0)


def fault_windows(t: np.ndarray, active: np.ndarray) -> list[tuple[float, float]]:
    """Maximal intervals (first, last sample time) where ``active`` (N,) is true."""
    active = np.asarray(active, dtype=bool)
    edges = np.diff(np.concatenate([[0], active.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, stops)]


def window_peaks(
    t: Float[np.ndarray, " N"],
    statistic: Float[np.ndarray, "N c"],
    active: Bool[np.ndarray, "N c"],
    *,
    dwell: float,
    arm_after: float = 0.0,
    grace: float = 0.0,
) -> list[dict]:
    r"""What a run's alarms would be at *any* threshold, per channel: the peak of the
    dwell-held statistic $m(t)$ (`dwell_peaks`) over each fault window $[a, b + g]$
    (``"window_peaks"``: the window is detected at a threshold $\tau$ below it), its peak
    over the rest of the armed run (``"healthy_peak"``, None if none: a false alarm at any
    $\tau$ below it) and how long that rest lasts (``"healthy_s"``, s). ``active`` (N, c) is
    the truth. With these, a detection rate and a false-alarm rate follow for every
    threshold without running anything again (`mirrorfdi.metrics.operating_curve`)."""
    t, statistic = _check(t, statistic)
    active = np.asarray(active, dtype=bool)
    if active.shape != statistic.shape:
        raise ShapeError(f"active {active.shape} must match the statistic {statistic.shape}.")
    armed = t >= arm_after
    n = _dwell_samples(t, dwell, "dwell")
    held = trailing_minimum(np.where(armed[:, None], statistic, 0.0), n)
    dt = (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else 0.0
    out = []
    for j in range(statistic.shape[1]):
        inside = np.zeros(len(t), dtype=bool)
        peaks = []
        for a, b in fault_windows(t, active[:, j]):
            window = (t >= a) & (t <= b + grace)
            inside |= window
            peaks.append(float(held[window, j].max()))
        rest = armed & ~inside
        out.append(
            {
                "window_peaks": peaks,
                "healthy_peak": float(held[rest, j].max()) if rest.any() else None,
                "healthy_s": float(rest.sum() * dt),
            }
        )
    return out


def thresholds_from_peaks(
    peaks: Float[np.ndarray, "R c"],
    *,
    false_alarm_rate: float,
    margin: float,
    floor: Float[np.ndarray, " c"] | float = 0.0,
    dwell: float,
    arm_after: float,
) -> Calibration:
    """`Calibration` from the `dwell_peaks` of R fault-free runs (R, c)."""
    peaks = np.asarray(peaks, dtype=float)
    if peaks.ndim != 2 or peaks.shape[0] < 1:
        raise ShapeError(f"expected peaks of shape (runs, c), got {peaks.shape}.")
    if not 0.0 < false_alarm_rate < 1.0:
        raise ValueError(f"false_alarm_rate must be in (0, 1), got {false_alarm_rate!r}.")
    if not margin >= 1.0:
        raise ValueError(f"margin must be >= 1, got {margin!r}.")
    q = np.quantile(peaks, 1.0 - false_alarm_rate, axis=0, method="higher")
    floor = np.broadcast_to(np.asarray(floor, dtype=float), q.shape).copy()
    return Calibration(
        threshold=np.maximum(margin * q, floor),
        peaks=peaks,
        false_alarm_rate=false_alarm_rate,
        margin=margin,
        floor=floor,
        dwell=dwell,
        arm_after=arm_after,
    )


def fdi_statistics(
    eta_hat: Float[np.ndarray, "N m"], fs_hat: Float[np.ndarray, "N q"]
) -> Float[np.ndarray, "N m+q"]:
    r"""The statistics side by side: $|1 - \hat\eta|$ per actuator, $|\hat f_s|$ per
    sensor channel."""
    eta_hat, fs_hat = np.asarray(eta_hat, dtype=float), np.asarray(fs_hat, dtype=float)
    if eta_hat.ndim != 2 or fs_hat.ndim != 2 or eta_hat.shape[0] != fs_hat.shape[0]:
        raise ShapeError(
            f"expected eta_hat (N, m) and fs_hat (N, q); got {eta_hat.shape}, {fs_hat.shape}."
        )
    return np.concatenate([np.abs(1.0 - eta_hat), np.abs(fs_hat)], axis=1)
