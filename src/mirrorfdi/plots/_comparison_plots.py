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
