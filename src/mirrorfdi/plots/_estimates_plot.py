"""Figures of an observer's run: fault estimates against the truth, and the Lyapunov monitor."""

import numpy as np
from matplotlib.figure import Figure

from ..systems import AbstractControlAffineSystem


def estimates_plot(
    system: AbstractControlAffineSystem,
    estimates: dict[str, np.ndarray],
    truth: dict[str, np.ndarray] | None = None,
    *,
    eta_hat: np.ndarray | None = None,
    scale: float = 1.0,
    unit: str = "",
    input_unit: str = "",
    title: str | None = None,
) -> Figure:
    r"""Four panels: $\hat\eta$ (or $\hat f_a$ without it), $\hat f_s$, the state-estimate
    error on the first ``n_sensor_faults`` states (needs ``truth``), and the residual.

    ``estimates`` holds the `ESTIMATE_ARRAYS`; ``truth`` (optional) the simulated ``x``,
    ``eta``, ``fa``, ``fs``, drawn dashed. Missing telemetry rows are shaded.
    """
    t = np.asarray(estimates["t"])
    fig = Figure(figsize=(12, 8), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    s_lab = f" ({unit})" if unit else ""
    u_lab = f" ({input_unit})" if input_unit else ""

    ax = axes[0, 0]
    for j, name in enumerate(system.actuator_fault_names):
        c = f"C{j}"
        if eta_hat is not None:
            ax.plot(t, eta_hat[:, j], color=c, label=name)
            if truth is not None:
                ax.plot(t, truth["eta"][:, j], color=c, ls="--", lw=1)
        else:
            ax.plot(t, estimates["fa_hat"][:, j], color=c, label=name)
            if truth is not None:
                ax.plot(t, truth["fa"][:, j], color=c, ls="--", lw=1)
    if eta_hat is not None:
        ax.set_title(r"effectiveness $\hat\eta$ (solid), true $\eta$ (dashed)")
        ax.set_ylabel(r"$\eta$")
        ax.set_ylim(-0.1, 1.4)
    else:
        ax.set_title(r"actuator fault $\hat f_a$ (solid), true (dashed)")
        ax.set_ylabel("$f_a$" + u_lab)
    ax.legend(loc="lower left", fontsize="small", ncols=2)

    ax = axes[0, 1]
    for j, name in enumerate(system.sensor_fault_names):
        ax.plot(t, scale * estimates["fs_hat"][:, j], color=f"C{j}", label=name)
        if truth is not None:
            ax.plot(t, scale * truth["fs"][:, j], color=f"C{j}", ls="--", lw=1)
    ax.set_title(r"sensor fault $\hat f_s$ (solid), true (dashed)")
    ax.set_ylabel("$f_s$" + s_lab)
    ax.legend(loc="upper right", fontsize="small")

    ax = axes[1, 0]
    if truth is not None and truth.get("x") is not None:
        err = estimates["x_hat"] - truth["x"]
        for i in range(system.n_sensor_faults):
            ax.plot(t, scale * err[:, i], color=f"C{i}", label=system.state_names[i])
        ax.set_title(r"state-estimate error $\hat x - x$")
        ax.legend(loc="upper right", fontsize="small")
    else:
        ax.set_title("state-estimate error: no true state")
    ax.set_ylabel("error" + s_lab)
    ax.set_xlabel("time (s)")

    ax = axes[1, 1]
    for i, name in enumerate(system.output_names):
        ax.plot(t, estimates["r"][:, i], color=f"C{i}", lw=1, label=name)
    ax.set_title(r"residual $r = y - h(\hat x) - E\hat f_s$ (SI units)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize="small", ncols=2)

    missing = np.asarray(estimates.get("missing", np.zeros(t.shape, bool)), bool)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        if missing.any():
            ax.fill_between(
                t,
                0,
                1,
                where=missing,
                color="red",
                alpha=0.15,
                transform=ax.get_xaxis_transform(),
                label=None,
            )
    if title:
        fig.suptitle(title)
    return fig


def lyapunov_plot(monitor, *, title: str | None = None) -> Figure:
    r"""$V(t)$, its state and weight parts, and the fitted envelope $V(0)e^{-at} + c/a$
    (log scale)."""
    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.subplots()
    ax.semilogy(monitor.t, monitor.V, color="k", label="V")
    ax.semilogy(monitor.t, monitor.state, color="C0", lw=1, label=r"$\frac{1}{2} e^T M e$")
    ax.semilogy(monitor.t, monitor.actuator, color="C1", lw=1, label="actuator weights")
    ax.semilogy(monitor.t, monitor.sensor, color="C2", lw=1, label="sensor weights")
    ax.semilogy(
        monitor.t,
        monitor.envelope,
        color="k",
        ls="--",
        label=f"envelope: a = {monitor.rate:.3g} 1/s, c/a = {monitor.ultimate_bound:.3g}",
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("V")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="small")
    ax.set_title(title or "Lyapunov monitor")
    return fig
