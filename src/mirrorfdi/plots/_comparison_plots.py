"""Figures that put several methods side by side on one run: state error, per-channel
estimates against the truth, and the alarm timeline against the true fault windows."""

import numpy as np
from matplotlib.figure import Figure

from ..metrics import fault_windows


def _grid(n: int, width: float = 12.0, height: float = 2.3):
    fig = Figure(figsize=(width, height * n + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    return fig, axes


def state_error_plot(
    t: np.ndarray,
    errors: dict[str, np.ndarray],
    names: tuple[str, ...],
    *,
    scale: float = 1.0,
    unit: str = "",
    title: str | None = None,
) -> Figure:
    """One panel per state: ``errors[label]`` (N, len(names)) of each method, scaled."""
    fig, axes = _grid(len(names))
    for i, (ax, name) in enumerate(zip(axes, names)):
        for j, (label, e) in enumerate(errors.items()):
            ax.plot(t, scale * np.asarray(e)[:, i], color=f"C{j}", lw=1, label=label)
        ax.set_ylabel(f"{name} error" + (f" ({unit})" if unit else ""))
        ax.axhline(0.0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncols=len(errors), fontsize="small")
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return fig


def channel_comparison_plot(
    t: np.ndarray,
    estimates: dict[str, np.ndarray],
    truth: np.ndarray,
    names: tuple[str, ...],
    *,
    ylabel: str,
    scale: float = 1.0,
    band: float | None = None,
    ylim: tuple[float, float] | None = None,
    title: str | None = None,
) -> Figure:
    """One panel per channel: each method's estimate (N, c) and the truth (dashed, with a
    +-``band`` tube when given), all times ``scale``."""
    fig, axes = _grid(len(names))
    truth = scale * np.asarray(truth)
    for i, (ax, name) in enumerate(zip(axes, names)):
        if band is not None:
            ax.fill_between(t, truth[:, i] - band, truth[:, i] + band, color="0.85", lw=0)
        ax.plot(t, truth[:, i], color="k", ls="--", lw=1.2, label="truth")
        for j, (label, e) in enumerate(estimates.items()):
            ax.plot(t, scale * np.asarray(e)[:, i], color=f"C{j}", lw=1, label=label)
        ax.set_ylabel(f"{name}: {ylabel}")
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncols=len(estimates) + 1, fontsize="small")
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return fig


def event_timeline_plot(
    t: np.ndarray,
    alarms: dict[str, np.ndarray],
    active: np.ndarray,
    channels: tuple[str, ...],
    *,
    title: str | None = None,
) -> Figure:
    """Per method a panel with one row per channel: the true fault windows (grey) and the
    intervals in alarm (coloured)."""
    fig, axes = _grid(len(alarms), height=0.35 * len(channels) + 0.6)
    t = np.asarray(t)
    for ax, (j, (label, alarm)) in zip(axes, enumerate(alarms.items())):
        for row, _ in enumerate(channels):
            y = len(channels) - 1 - row
            for a, b in fault_windows(t, np.asarray(active)[:, row]):
                ax.barh(y, b - a, left=a, height=0.8, color="0.8", lw=0)
            for a, b in fault_windows(t, np.asarray(alarm)[:, row]):
                ax.barh(y, max(b - a, t[1] - t[0]), left=a, height=0.4, color=f"C{j}", lw=0)
        ax.set_yticks(range(len(channels)), list(reversed(channels)))
        ax.set_ylabel(label)
        ax.set_xlim(t[0], t[-1])
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_title("true fault windows (grey) and alarms (coloured)", fontsize="medium")
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return fig


def hypothesis_fit_plot(
    t: np.ndarray,
    fit: np.ndarray,
    labels: list[str],
    tau: float,
    *,
    best: np.ndarray | None = None,
    title: str | None = None,
) -> Figure:
    """The fit statistic $J_H(t)$ (H, N) of every fault hypothesis (log scale) against the
    fit threshold ``tau`` (dashed): the no-fault hypothesis in black, those that were ever
    the diagnosis (``best`` (N,), -1 for none) in colour, the rest in grey."""
    fig = Figure(figsize=(12.0, 4.2), layout="constrained")
    ax = fig.subplots()
    fit = np.asarray(fit)
    chosen = [] if best is None else [int(i) for i in np.unique(best[best > 0])]
    for i, label in enumerate(labels):
        if i == 0:
            ax.plot(t, fit[i], color="k", lw=1.2, label=label)
        elif i in chosen:
            ax.plot(t, fit[i], color=f"C{chosen.index(i)}", lw=1.2, label=label)
        else:
            ax.plot(t, fit[i], color="0.75", lw=0.6)
    ax.axhline(tau, color="k", ls="--", lw=1, label="fit threshold")
    ax.set_yscale("log")
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("whitened residual, window mean")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper right", fontsize="small", ncols=2)
    ax.set_title(
        "a hypothesis fits below the threshold; the fewest channels that fit win", fontsize="medium"
    )
    if title:
        fig.suptitle(title)
    return fig
