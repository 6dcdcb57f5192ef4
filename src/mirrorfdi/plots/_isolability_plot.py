"""Figures of an isolability report: angles over time, and the pairwise heat map."""

import numpy as np
from matplotlib.figure import Figure

from ..geometry import IsolabilityReport

_FLOOR_DEG = 1e-10  # angles below this (rounding level) are drawn on the floor of the log axis


def isolability_angles_plot(report: IsolabilityReport) -> Figure:
    """Each channel's minimal angle to its residue over time (deg, log scale), with the
    isolability tolerance; channels whose signature is zero at this order are listed."""
    fig = Figure(figsize=(11, 6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    tol_deg = np.degrees(report.tol)
    undefined = []
    for ax, (kind, title) in zip(axes, (("a", "actuator channels"), ("s", "sensor channels"))):
        for k, name in enumerate(report.channel_names):
            if not name.startswith(kind):
                continue
            if not report.defined[:, k].any():
                undefined.append(f"{name} ({report.labels[k]})")
                continue
            deg = np.degrees(np.where(report.defined[:, k], report.angles[:, k], np.nan))
            ax.plot(report.t, np.maximum(deg, _FLOOR_DEG), label=f"{name} {report.labels[k]}")
        ax.axhline(tol_deg, color="k", ls="--", lw=1, label=f"tolerance {report.tol:g} rad")
        ax.set_yscale("log")
        ax.set_ylim(_FLOOR_DEG / 2, 180)
        ax.set_title(title)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="lower right", fontsize="small")
    axes[0].set_ylabel(f"minimal angle to residue (deg; {_FLOOR_DEG:g} = zero to rounding)")
    note = f"; signature zero at this order: {', '.join(undefined)}" if undefined else ""
    fig.suptitle(
        f"Principal-angle isolability, R = {report.order}, {report.variant} variant{note}",
        fontsize="medium",
    )
    return fig


def pairwise_angles_plot(report: IsolabilityReport, quantile: float = 0.0) -> Figure:
    """Heat map of the pairwise angles between channels (deg), at the given ``quantile`` over
    time (0 = the worst instant), annotated, with the binary structure matrix beside it."""
    # NaN marks the diagonal and undefined channels; rank them below everything else.
    finite = np.where(np.isnan(report.pairwise), -1.0, report.pairwise)
    low = np.degrees(np.quantile(finite, quantile, axis=0))
    low[low < 0] = np.nan
    q = len(report.channel_names)
    ticks = [f"{n}\n{lab}" for n, lab in zip(report.channel_names, report.labels)]
    fig = Figure(figsize=(13, 5.5), layout="constrained")
    ax, ax2 = fig.subplots(1, 2)
    im = ax.imshow(low, cmap="viridis", vmin=0, vmax=90)
    for i in range(q):
        for j in range(q):
            if i != j and np.isfinite(low[i, j]):
                ax.text(
                    j,
                    i,
                    f"{low[i, j]:.2g}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="w" if low[i, j] < 45 else "k",
                )
    fig.colorbar(im, ax=ax, label="angle (deg)")
    ax.set_title(f"pairwise angles, {'minimum' if quantile == 0 else f'q{quantile:g}'} over time")
    matrix = report.isolability_matrix(quantile=quantile)
    ax2.imshow(matrix, cmap="Greys", vmin=0, vmax=1.5)
    for i in range(q):
        for j in range(q):
            ax2.text(
                j,
                i,
                str(matrix[i, j]),
                ha="center",
                va="center",
                fontsize=8,
                color="w" if matrix[i, j] else "k",
            )
    ax2.set_title(f"isolability matrix (1: angle > {report.tol:g} rad)")
    for a in (ax, ax2):
        a.set_xticks(range(q), ticks, fontsize=7)
        a.set_yticks(range(q), ticks, fontsize=7)
    fig.suptitle(f"R = {report.order}, {report.variant} variant", fontsize="medium")
    return fig
