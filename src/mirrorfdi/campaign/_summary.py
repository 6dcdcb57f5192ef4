"""Distributions of per-run metrics, per method: a summary table and box plots."""

import math

import numpy as np
from matplotlib.figure import Figure


def _values(rows, group, key, by):
    out = []
    for r in rows:
        v = r.get(key)
        if r.get(by) == group and v is not None and not (isinstance(v, float) and math.isnan(v)):
            out.append(float(v))
    return np.asarray(out)


def summarise(rows: list[dict], metrics: list[str], *, by: str = "method") -> dict:
    """``{group: {metric: {"n", "median", "p10", "p90", "mean", "max"}}}`` over the rows of
    each ``by`` group; missing values (None, NaN: no such time in a run) are left out and
    counted in ``n`` only when present."""
    groups = list(dict.fromkeys(r[by] for r in rows))  # in the order the rows give
    out = {}
    for g in groups:
        out[g] = {}
        for m in metrics:
            v = _values(rows, g, m, by)
            out[g][m] = (
                {
                    "n": int(v.size),
                    "median": float(np.median(v)),
                    "p10": float(np.quantile(v, 0.1)),
                    "p90": float(np.quantile(v, 0.9)),
                    "mean": float(v.mean()),
                    "max": float(v.max()),
                }
                if v.size
                else {"n": 0, "median": None, "p10": None, "p90": None, "mean": None, "max": None}
            )
    return out


def distribution_plot(
    rows: list[dict],
    metrics: list[tuple[str, str, float]],
    *,
    by: str = "method",
    title: str | None = None,
) -> Figure:
    """One box plot per metric ``(key, label, scale)``, a box per ``by`` group (whiskers at
    the 5th and 95th percentiles, points beyond them drawn)."""
    groups = list(dict.fromkeys(r[by] for r in rows))  # in the order the rows give
    cols = min(3, len(metrics))
    n_rows = math.ceil(len(metrics) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.2 * n_rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(n_rows, cols)).ravel()
    for ax, (key, label, scale) in zip(axes, metrics):
        data = [scale * _values(rows, g, key, by) for g in groups]
        shown = [d if d.size else np.array([np.nan]) for d in data]
        ax.boxplot(shown, whis=(5, 95), tick_labels=[str(g).upper() for g in groups])
        ax.set_title(label, fontsize="medium")
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[len(metrics) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return fig


def _peaks(rows, names):
    windows = [[list(r.get(f"window_peaks {n}") or []) for n in names] for r in rows]
    healthy = np.array(
        [
            [
                np.nan if r.get(f"healthy_peak {n}") is None else r[f"healthy_peak {n}"]
                for n in names
            ]
            for r in rows
        ],
        dtype=float,
    ).reshape(len(rows), len(names))
    seconds = np.array(
        [[r.get(f"healthy_s {n}") or 0.0 for n in names] for r in rows], dtype=float
    ).reshape(len(rows), len(names))
    return windows, healthy, seconds


def detection_rates(
    rows: list[dict],
    channel_names,
    thresholds: dict,
    *,
    scales=None,
    level: float = 0.95,
    by: str = "method",
) -> dict:
    """Per ``by`` group of fault-run rows (those not diverged): the false-alarm and
    missed-detection rates at its thresholds with their ``level`` intervals, and its
    operating curve as the thresholds scale (`mirrorfdi.metrics.operating_curve`).

    - ``runs_with_false_alarm``: the share of runs that raised one, Clopper-Pearson;
    - ``false_alarms_per_hour``: false alarms per hour of healthy channel time, Garwood;
    - ``missed_detection``: the share of fault windows missed, Clopper-Pearson (windows of
      one run are not independent: the interval is narrower than the runs justify).

    The rows carry ``false_alarms``, ``faults``, ``missed`` and, per channel ``n``,
    ``window_peaks n``, ``healthy_peak n`` and ``healthy_s n``."""
    from ..metrics import operating_curve, proportion_interval, rate_interval

    scales = np.geomspace(0.1, 30.0, 61) if scales is None else np.asarray(scales, dtype=float)
    scales = np.union1d(scales, [1.0])
    out = {}
    for g in dict.fromkeys(r[by] for r in rows):
        mine = [r for r in rows if r[by] == g and not r.get("diverged")]
        if not mine:
            continue
        windows, healthy, seconds = _peaks(mine, channel_names)
        hours = float(seconds.sum()) / 3600.0
        n_fa = sum(int(r["false_alarms"]) for r in mine)
        with_fa = sum(int(r["false_alarms"]) > 0 for r in mine)
        faults = sum(int(r["faults"]) for r in mine)
        missed = sum(int(r["missed"]) for r in mine)
        curve = operating_curve(windows, healthy, seconds, thresholds[g], scales)
        out[g] = {
            "runs": len(mine),
            "runs_with_false_alarm": {
                "k": with_fa,
                "n": len(mine),
                "rate": with_fa / len(mine),
                "interval": proportion_interval(with_fa, len(mine), level),
            },
            "false_alarms_per_hour": {
                "k": n_fa,
                "healthy_hours": hours,
                "rate": n_fa / hours if hours else None,
                "interval": rate_interval(n_fa, hours, level) if hours else None,
            },
            "missed_detection": {
                "k": missed,
                "n": faults,
                "rate": missed / faults if faults else None,
                "interval": proportion_interval(missed, faults, level),
            },
            "level": level,
            "operating_curve": {
                k: np.asarray(v).tolist() if np.ndim(v) else v for k, v in curve.items()
            },
        }
    return out


def operating_plot(rates: dict, *, title: str | None = None) -> Figure:
    """Detection rate against false alarms per hour, a curve per group as the thresholds
    scale, the calibrated thresholds (scale 1) marked."""
    fig = Figure(figsize=(6.0, 4.2), layout="constrained")
    ax = fig.subplots()
    for g, r in rates.items():
        c = r["operating_curve"]
        x, y = np.asarray(c["false_alarms_per_hour"]), np.asarray(c["detection_rate"])
        (line,) = ax.plot(x, y, label=str(g).upper())
        at = int(np.argmin(np.abs(np.asarray(c["scale"]) - 1.0)))
        ax.plot(x[at], y[at], "o", color=line.get_color())
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlabel("false alarms per hour of healthy channel time")
    ax.set_ylabel("fault windows detected")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(title="dot: calibrated thresholds", fontsize="small")
    if title:
        ax.set_title(title, fontsize="medium")
    return fig
