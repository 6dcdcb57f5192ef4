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
