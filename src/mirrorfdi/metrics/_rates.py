r"""Rates over many runs, with their confidence intervals, and the operating curve of a
detector (detection rate against false alarms per hour as its thresholds scale).

*Exact* intervals: for $k$ successes in $n$ trials the Clopper-Pearson interval
$[B(\alpha/2; k, n - k + 1),\ B(1 - \alpha/2; k + 1, n - k)]$ ($B$ the beta quantile); for
$k$ events in an exposure $T$ (hours) the Garwood interval
$[\chi^2(\alpha/2; 2k) / 2T,\ \chi^2(1 - \alpha/2; 2k + 2) / 2T]$. Both hold their level
for every $n$ and $k$ (they are conservative), and both take the trials or events as
independent: true of runs, which are drawn independently; fault windows of one run share
its plant and its noise, so an interval over windows is narrower than the runs alone
justify.
"""

import numpy as np


def proportion_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of the proportion ``k / n`` (``(nan, nan)`` when n = 0)."""
    if not 0 <= k <= n:
        raise ValueError(f"expected 0 <= k <= n, got k = {k}, n = {n}.")
    if n == 0:
        return (float("nan"), float("nan"))
    from scipy import stats  # here: importing scipy.stats costs a command 0.5 to 1.5 s

    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="exact")
    return (float(ci.low), float(ci.high))


def rate_interval(k: int, exposure: float, level: float = 0.95) -> tuple[float, float]:
    """Garwood interval of the rate of ``k`` events over ``exposure`` (any unit: per hour
    when the exposure is in hours)."""
    if k < 0 or not exposure > 0:
        raise ValueError(f"expected k >= 0 events over an exposure > 0, got {k} and {exposure}.")
    from scipy import stats

    a = 1.0 - level
    low = stats.chi2.ppf(a / 2, 2 * k) / 2 if k > 0 else 0.0
    high = stats.chi2.ppf(1 - a / 2, 2 * k + 2) / 2
    return (float(low / exposure), float(high / exposure))


def operating_curve(
    window_peaks: list[list[list[float]]],
    healthy_peaks: np.ndarray,
    healthy_s: np.ndarray,
    threshold: np.ndarray,
    scales: np.ndarray,
) -> dict:
    r"""Detection rate and false alarms per hour of thresholds ``scale * threshold``, for
    each scale, from what `mirrorfdi.decisions.window_peaks` stored of R runs on c channels:
    ``window_peaks[r][j]`` the peaks over channel j's fault windows in run r,
    ``healthy_peaks`` (R, c) the peaks outside them (NaN: no such time), ``healthy_s`` (R, c)
    how long that is. A window is detected when its peak exceeds the threshold; a run and
    channel has a false alarm when its healthy peak does (at most one per run and channel,
    so the rate counts channels whose alarm went on in healthy time, per hour of healthy
    channel time). Returns ``{"scale", "detection_rate", "false_alarms_per_hour",
    "windows", "healthy_hours"}``."""
    threshold = np.asarray(threshold, dtype=float)
    healthy_peaks = np.asarray(healthy_peaks, dtype=float)
    healthy_s = np.asarray(healthy_s, dtype=float)
    c = threshold.shape[0]
    if healthy_peaks.shape != healthy_s.shape or healthy_peaks.shape[1:] != (c,):
        raise ValueError(
            f"expected healthy peaks and times of shape (runs, {c}); got {healthy_peaks.shape} "
            f"and {healthy_s.shape}."
        )
    per_channel = [
        np.asarray([p for run in window_peaks for p in run[j]], dtype=float) for j in range(c)
    ]
    windows = sum(p.size for p in per_channel)
    hours = float(np.nansum(healthy_s)) / 3600.0
    scales = np.asarray(scales, dtype=float)
    detection, false = [], []
    for s in scales:
        tau = s * threshold
        hit = sum(int((p > tau[j]).sum()) for j, p in enumerate(per_channel))
        detection.append(hit / windows if windows else np.nan)
        fa = np.nansum(np.where(np.isnan(healthy_peaks), 0, healthy_peaks > tau[None, :]))
        false.append(fa / hours if hours else np.nan)
    return {
        "scale": scales,
        "detection_rate": np.asarray(detection),
        "false_alarms_per_hour": np.asarray(false),
        "windows": windows,
        "healthy_hours": hours,
    }
