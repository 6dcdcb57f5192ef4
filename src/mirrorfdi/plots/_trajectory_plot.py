"""Figure of one closed-loop run: tracking, inputs and the true fault signals."""

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from ..simulation import Trajectory
from ..systems import AbstractControlAffineSystem


def trajectory_plot(
    trajectory: Trajectory,
    system: AbstractControlAffineSystem,
    *,
    reference: np.ndarray | None = None,
    tracked: Sequence[int] | None = None,
    scale: float = 1.0,
    unit: str = "",
    input_unit: str = "",
    title: str | None = None,
) -> Figure:
    """Six panels: tracked states against the reference, tracking error, commanded and
    applied inputs, actuator fault signal $f_a$, effectiveness $\\eta$, sensor fault $f_s$.

    **Arguments:**

    - ``reference``: (N, len(tracked)) reference for the tracked states, or ``None``.
    - ``tracked``: state indices to show in the first two panels (default: all states).
    - ``scale``, ``unit``: display scaling for tracked states and sensor faults (e.g.
      ``180/pi`` and ``"deg"``); ``input_unit`` labels inputs and $f_a$.

    Raises `DivergenceError` for a diverged run instead of drawing it.
    """
    trajectory.raise_if_diverged()
    if np.ndim(trajectory.t) != 1:
        raise ValueError("trajectory_plot draws one run; index a batch first (trajectory[i]).")
    t = np.asarray(trajectory.t)
    x = np.asarray(trajectory.x)
    tracked = list(range(system.n_states)) if tracked is None else list(tracked)
    names = [system.state_names[i] for i in tracked]
    if reference is not None and np.shape(reference) != (t.size, len(tracked)):
        raise ValueError(
            f"reference must have shape {(t.size, len(tracked))}, got {np.shape(reference)}."
        )

    fig = Figure(figsize=(12, 10), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    colors = [f"C{i}" for i in range(10)]
    u_lab = f" ({input_unit})" if input_unit else ""
    s_lab = f" ({unit})" if unit else ""

    ax = axes[0, 0]
    for c, i, name in zip(colors, tracked, names):
        ax.plot(t, scale * x[:, i], color=c, label=name)
        if reference is not None:
            ax.plot(t, scale * reference[:, tracked.index(i)], color=c, ls="--", lw=1)
    ax.set_title("states (solid) and reference (dashed)")
    ax.set_ylabel(s_lab.strip(" ()") or "state")
    ax.legend(loc="upper right", fontsize="small")

    ax = axes[0, 1]
    if reference is not None:
        for c, i, name in zip(colors, tracked, names):
            ax.plot(t, scale * (x[:, i] - reference[:, tracked.index(i)]), color=c, label=name)
        ax.set_title("tracking error (state - reference)")
        ax.legend(loc="upper right", fontsize="small")
    else:
        ax.set_title("tracking error: no reference given")
    ax.set_ylabel(s_lab.strip(" ()") or "error")

    ax = axes[1, 0]
    for c, j, name in zip(colors, range(system.n_inputs), system.input_names):
        ax.plot(t, trajectory.u_cmd[:, j], color=c, ls="--", lw=1)
        ax.plot(t, trajectory.u_applied[:, j], color=c, label=name)
    ax.set_title("inputs: commanded (dashed), applied (solid)")
    ax.set_ylabel("input" + u_lab)
    ax.legend(loc="upper right", fontsize="small", ncols=2)

    ax = axes[1, 1]
    for c, j, name in zip(colors, range(system.n_actuator_faults), system.actuator_fault_names):
        ax.plot(t, trajectory.fa[:, j], color=c, label=name)
    ax.set_title(r"actuator fault signal $f_a = (\eta - 1)u + b$")
    ax.set_ylabel("$f_a$" + u_lab)
    ax.legend(loc="upper right", fontsize="small", ncols=2)

    ax = axes[2, 0]
    for c, j, name in zip(colors, range(system.n_actuator_faults), system.actuator_fault_names):
        ax.plot(t, trajectory.eta[:, j], color=c, label=name)
    ax.set_title(r"actuator effectiveness $\eta$")
    ax.set_ylim(-0.05, 1.1)
    ax.set_xlabel("time (s)")
    ax.legend(loc="lower right", fontsize="small", ncols=2)

    ax = axes[2, 1]
    for c, j, name in zip(colors, range(system.n_sensor_faults), system.sensor_fault_names):
        ax.plot(t, scale * trajectory.fs[:, j], color=c, label=name)
    ax.set_title("sensor fault signal $f_s$")
    ax.set_ylabel("$f_s$" + s_lab)
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize="small")

    for ax in axes.flat:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig
