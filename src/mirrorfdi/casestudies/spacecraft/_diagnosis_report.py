"""The report of `mirrorfdi diagnose`: what was found, and what the diagnosis assumed."""

import numpy as np

from ._reproduce import DECISIONS


def _model_paragraph(info: dict) -> str:
    if info["wheel_speeds"]:
        text = (
            "The file has the wheel speeds (up to "
            f"{info['wheel_speed_max_rpm']:.0f} rpm): the estimator models the body carrying "
            "spinning wheels, their measured momentum a known input (the gyroscopic torque "
            "omega x J_w A Omega). "
        )
        balance = info["wheel_torque_balance"]
        if info["wheel_decisions"] == "wheel speeds":
            text += (
                "The wheel decisions rest on the torque each wheel delivered, read off its "
                "tachometer and the body's rates (its axial momentum changes by that torque "
                "alone: tau_i = -J_w (dOmega_i + a_i . domega) / dt), which the body's inertia "
                "does not enter; the observer's own eta_hat is `eta_hat_observer` in "
                f"estimates.npz. The wheels' torque balance holds (ratio {balance:.3g} on the "
                "healthiest wheel, against 1)" + _thresholds_compared(info) + "."
            )
        elif info["wheel_decisions_asked"] == "observer":
            text += (
                "The wheel decisions rest on the estimator's eta_hat, as asked "
                "(`--wheel-decisions observer`)."
            )
        elif balance is None:
            text += (
                "The wheels' torque balance could not be checked: no wheel's torque RMS "
                "reached the excitation gate; the wheel decisions rest on the estimator's "
                "eta_hat."
            )
        elif abs(balance - 1.0) <= info["wheel_balance_tolerance"]:
            text += (
                "The wheels' torque balance holds (ratio "
                f"{balance:.3g} on the healthiest wheel), but the tachometers tell a change of "
                "effectiveness much less well than the estimator here (noisy wheel speeds)"
                + _thresholds_compared(info)
                + ": the wheel decisions rest on the estimator's eta_hat."
            )
        else:
            text += (
                "**The wheels' torque balance does not hold** with the model's wheel inertia "
                f"(J_w = 0.01 kg m^2): the healthiest wheel delivers {balance:.3g} times its "
                "command by its tachometer, beyond the "
                f"{info['wheel_balance_tolerance']:.0%} tolerance, so the wheel speeds are in "
                "other units or the wheels' inertia differs; the wheel decisions rest on the "
                "observer's eta_hat."
            )
    else:
        text = (
            "**The file has no wheel speeds** (`wheel_speed_1` .. `wheel_speed_4`): the "
            "estimator models the spacecraft without wheel momentum, and the calibration "
            "assumes a plant without it. If the wheels carry momentum, their gyroscopic "
            "torque omega x J_w A Omega is not modelled and reads as a fault on every "
            "wheel: on this case study's plant with wheel momentum, every fault-free file "
            "without its wheel speeds raised false alarms, 23 to 60 over 5 files "
            "(docs/decisions.md). Record the tachometers to diagnose such a spacecraft."
        )
    c = info["contraction"]
    if c is not None:
        text += (
            f" The observer's gain contracts at {c['min_along_file']:.3g} 1/s or more along "
            f"the file (designed for {c['design_rate']:g})"
            + (
                f"; below half of that, it was designed again along the file "
                f"({c['redesigned_min_along_file']:.3g} 1/s)."
                if "redesigned_min_along_file" in c
                else "."
            )
        )
    return text


def _thresholds_compared(info: dict) -> str:
    t = info["wheel_thresholds"]
    if "wheel speeds" not in t:
        return ""
    return (
        f" (calibrated wheel threshold {t['wheel speeds']:.3g} by the tachometers, "
        f"{t['observer']:.3g} by the estimator)"
    )


def _control_rate(info: dict) -> str:
    source = info["control_rate_source"]
    if source == "given":
        return source
    if source == "read off the wheels' torque balance":
        b = info["torque_balance_scatter"]
        return (
            f"{source}: the commands change at every sample, and the torque each wheel "
            f"delivered strays from them by {1e3 * b['scatter']:.3g} mN m (robust std), "
            f"where the rates' noise explains {1e3 * b['predicted']:.3g}, with a lag-one "
            f"correlation of {b['lag1']:.2f}, not the -0.5 of noise: the command changes "
            "within a sample, so the loop runs faster than the telemetry, and the "
            "calibration takes the simulator's step"
        )
    if info["control_period_samples"] > 1:
        return f"{source}: the commands are held over {info['control_period_samples']} samples"
    return (
        f"{source}: they change at every sample, so the loop runs at the telemetry's rate or "
        "faster, and the calibration takes the telemetry's"
    )


def _tachometers(info: dict) -> str:
    if not info["wheel_speed_noise_rad_s"]:
        return ""
    b = info["torque_balance_scatter"]
    return (
        f" The wheel speeds carry noise of about {info['wheel_speed_noise_rad_s']:.3g} rad/s: "
        f"the torque each wheel delivered strays from its command by {1e3 * b['scatter']:.3g} "
        f"mN m (robust std) where the rates' noise explains {1e3 * b['predicted']:.3g}, with "
        f"the lag-one correlation of differenced white noise ({b['lag1']:.2f}); the "
        "calibration runs carry it too."
    )


def diagnosis_report(path, tel, result, info, plan, threshold, names, step) -> str:
    """report.md without its figures: events, the model and the calibration in words, the
    thresholds, and the score against the truth when there is one."""
    from ...metrics import markdown_table

    noise = info["noise_used"]
    lines = [
        f"# Diagnosis of `{path}`",
        "",
        f"{len(tel.t)} samples every {step:g} s ({1 / step:g} Hz), "
        f"{result['missing_samples']} missing (held); input {tel.input_kind}; "
        f"observer {result['method'].upper()}; thresholds {result['threshold_source']}.",
        "",
        "Isolated (in alarm at some time): "
        + (", ".join(result["isolated"]) if result["isolated"] else "no channel")
        + ".",
        "",
        "## Events",
        "",
        markdown_table(
            ["channel", "detected at (s)", "cleared at (s)", "size", "torque RMS (mN m)"],
            [
                [
                    e["channel"],
                    e["detected_at"],
                    e["cleared_at"],
                    e["size"],
                    None if e["kind"] != "actuator" else 1e3 * e["torque_rms_at_detection_N_m"],
                ]
                for e in result["events"]
            ],
        ),
        "size: median eta_hat for a wheel, the largest |fs_hat| (rad, signed) for a sensor. "
        f"torque RMS: a wheel's commanded torque over the {DECISIONS['eta_window_s']:g} s "
        "eta window when the alarm rose (averaged over "
        f"{DECISIONS['eta_smooth_s']:g} s first, as eta_hat is), what its eta_hat had to go "
        "on: a loss changes the torque by (1 - eta) times this.",
        "",
        "## Model and calibration",
        "",
        _model_paragraph(info),
        "",
        f"Noise {noise['attitude_rad']:.3g} rad on the attitude and {noise['rate_rad_s']:.3g} "
        f"rad/s on the rates ({info['noise_source']}); the control loop at "
        f"{info['control_rate_hz']:g} Hz ({_control_rate(info)}).{_tachometers(info)}",
        "",
    ]
    if plan is not None:
        lines += [
            "The thresholds were calibrated on " + plan.describe(),
            "",
            "Cached: the calibration was found in the calibration cache."
            if result["calibration_cached"]
            else "",
        ]
    lines += ["## Thresholds", "", markdown_table(list(names), [list(np.asarray(threshold))])]
    if result["metrics"] is not None:
        d = result["metrics"]["detection"]
        lines += [
            "## Against the recorded truth",
            "",
            f"{d['detected']} of {d['faults']} fault windows detected, {d['missed']} missed, "
            f"{d['false_alarms']} false alarms.",
            "",
        ]
    return "\n".join(lines) + "\n"
