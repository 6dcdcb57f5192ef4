"""The figures of `mirrorfdi reproduce`: the estimates against the truth, the alarms,
isolability along the nominal loop, and the wheels' null direction."""

import numpy as np


def _figures(out, results, detections, system, methods, seeds) -> list[str]:
    from ...geometry import default_order, isolability_along, relative_degree
    from ...plots import (
        channel_comparison_plot,
        event_timeline_plot,
        isolability_angles_plot,
        state_error_plot,
    )
    from . import nominal_samples
    from ._reproduce import DECISIONS, RunSpec, channels

    mrad = 1e3
    written = []

    def save(fig, name):
        fig.savefig(out / name, dpi=100)
        written.append(name)

    for s in ("A", "B"):
        runs = {m: results[RunSpec(s, m, False)] for m in methods}
        t = runs["md"]["t"]
        save(
            state_error_plot(
                t,
                {
                    m.upper(): r["x_hat"][:, :3] - r["x"][:, :3]
                    for m, r in runs.items()
                    if m in ("md", "gd")
                },
                tuple(system.state_names[:3]),
                scale=mrad,
                unit="mrad",
                title=f"Scenario {s}: attitude estimation error, MD vs GD (no noise)",
            ),
            f"state_error_{s}.png",
        )
        save(
            channel_comparison_plot(
                t,
                {m.upper(): r["eta_hat"] for m, r in runs.items()},
                runs["md"]["eta"],
                tuple(system.actuator_fault_names),
                ylabel=r"$\hat\eta$",
                band=0.05,
                ylim=(-0.1, 1.5),
                title=f"Scenario {s}: wheel effectiveness (window {DECISIONS['eta_window_s']:g} s, "
                f"mean over {DECISIONS['eta_smooth_s']:g} s) "
                "against the truth +-0.05 (no noise)",
            ),
            f"eta_{s}.png",
        )
        save(
            channel_comparison_plot(
                t,
                {m.upper(): r["fa_hat"] for m, r in runs.items()},
                runs["md"]["fa"],
                tuple(system.actuator_fault_names),
                ylabel="$f_a$ (mN m)",
                scale=1e3,
                title=f"Scenario {s}: actuator fault estimates against the truth (no noise)",
            ),
            f"actuator_faults_{s}.png",
        )
        if s == "B":
            save(
                channel_comparison_plot(
                    t,
                    {m.upper(): r["fs_hat"] for m, r in runs.items()},
                    runs["md"]["fs"],
                    tuple(system.sensor_fault_names),
                    ylabel="$f_s$ (mrad)",
                    scale=mrad,
                    title="Scenario B: sensor fault estimates against the truth (no noise)",
                ),
                "sensor_faults_B.png",
            )
        active = np.concatenate([runs["md"]["fa_active"], runs["md"]["fs_active"]], axis=1)
        save(
            event_timeline_plot(
                t,
                {m.upper(): detections[RunSpec(s, m, False)].alarm for m in methods},
                active,
                channels(system)[0],
                title=f"Scenario {s}: alarms (no noise)",
            ),
            f"events_{s}.png",
        )
    save(_null_direction_figure(results, system, methods), "null_direction_B.png")
    nominal = nominal_samples(sample_step=0.1)
    order = default_order(relative_degree(system, nominal.x[0]))
    report = isolability_along(system, nominal.t, nominal.x, nominal.u_cmd, order=order)
    save(isolability_angles_plot(report), "isolability.png")
    return written


def _null_direction_figure(results, system, methods):
    """Scenario B without noise: the part of each actuator-fault estimate along the null
    direction, which the outputs cannot see, and the body-torque error, which they do."""
    from ...plots import channel_comparison_plot
    from ._reproduce import NULL_DIRECTION, RunSpec

    runs = {}
    for m in ("md", "gd"):
        for shared in (False, True):
            spec = RunSpec("B", m, False, shared=shared)
            if m in methods and spec in results:
                runs[m.upper() + (" shared" if shared else "")] = results[spec]
    axes = np.asarray(system.axes)
    first = next(iter(runs.values()))

    def split(fa_hat, fa):
        return np.stack(
            [fa_hat @ NULL_DIRECTION, np.linalg.norm((fa_hat - fa) @ axes.T, axis=1)], 1
        )

    return channel_comparison_plot(
        first["t"],
        {label: split(r["fa_hat"], r["fa"]) for label, r in runs.items()},
        np.stack([first["fa"] @ NULL_DIRECTION, np.zeros(len(first["t"]))], 1),
        ("n^T fa", "|A (fa_hat - fa)|"),
        ylabel="mN m",
        scale=1e3,
        title="Scenario B (no noise): the actuator estimates along the wheels' null direction "
        "n, which the outputs cannot see,\nand the body-torque error, which they do "
        "(shared: the actuator features shared by every wheel, as in the paper)",
    )
