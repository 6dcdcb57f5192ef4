"""report.md of a case's diagnosis, from diagnosis.json's content alone."""

from ..metrics import fmt, markdown_table


def _estimator_sentence(method: str, est: dict, built: dict) -> str:
    if method in ("ekf", "ukf"):
        return (
            f"{method.upper()} on the augmented state (x, eta, f_s), its random walks set by "
            f"the adaptation rates, {fmt(est['adaptation_rate'])} 1/s for the actuators and "
            f"{fmt(est['sensor_adaptation_rate'])} 1/s for the sensors "
            "(mirrorfdi.diagnosis._estimator); one RK4 step per sample."
        )
    return (
        f"{method.upper()} with the fixed features (per actuator channel its own input and a "
        "constant, per sensor channel a constant; docs/own-system.md). Contraction rate "
        f"{fmt(est['rate'])} 1/s asked, {fmt(built['contraction_achieved_per_s'])} 1/s "
        f"achieved along the nominal run ({built['nominal_samples']} samples); "
        f"{built['substeps']} RK4 step(s) per sample."
    )


def _hypotheses_section(iso: dict, dec: dict) -> list[str]:
    cal = iso["fit_threshold_calibration"]
    shares = iso["samples_diagnosed_as"]
    total = sum(shares.values())
    return [
        "## Isolation by fault hypotheses",
        "",
        f"Every set of at most {iso['max_faults']} faulty channels ({iso['hypotheses']} "
        "hypotheses, the empty one included) had its own estimator, only its channels "
        "adapting. A hypothesis fits while its whitened residual, averaged over the last "
        f"{fmt(iso['fit_window_s'])} s, stays below {fmt(iso['fit_threshold'])} "
        f"({fmt(dec['margin'])} x the largest of the fault-free records' peaks, "
        f"{fmt(cal['fault_free_peak_max']['no fault'])}; never below the number of "
        f"outputs) or below {fmt(iso['fit_share'])} of the no-fault hypothesis's. A channel "
        "is isolated while it is in every fitting hypothesis of the fewest channels; where "
        "none fits (a fault's onset still in the window) only the channels isolated over "
        "the whole window before stay isolated. The thresholds above "
        "are reported, but they do not decide here.",
        "",
        markdown_table(
            ["diagnosis", "share of the samples"],
            [[k, f"{100 * v / total:.1f} %"] for k, v in shares.items()],
        ),
        "",
        "![hypotheses](hypotheses.png)",
        "",
    ]


def diagnosis_report(result: dict) -> str:
    """The report: what was read, the estimator, the thresholds and where they came from,
    the events, and against a truth the detections and false alarms."""
    est, built = result["estimator"], result["estimator"]["built"]
    dec = result["decisions"]
    lines = [
        f"# Diagnosis of {result['telemetry']}",
        "",
        f"Case: {result['case']} ({result['case_file']}). {result['samples']} samples every "
        f"{fmt(result['sample_step_s'])} s, {result['missing_samples']} missing (the last "
        "complete row held over them).",
        "",
        f"**Isolated:** {', '.join(result['isolated']) or 'none'}.",
        "",
        "## Estimator",
        "",
        _estimator_sentence(result["method"], est, built),
        "",
    ]
    if "loop_gain_actuators" in built:
        lines += [
            f"Adaptation rates {fmt(built['adaptation_rate_per_s'])} 1/s on the actuator "
            f"channels and {fmt(built['sensor_adaptation_rate_per_s'])} 1/s on the sensor "
            "channels (the gains follow from the linearised loop).",
            "",
        ]
    scales = built["input_scale"] | built["sensor_scale"]
    lines += [
        markdown_table(["channel", "scale (model units)"], [[k, v] for k, v in scales.items()]),
        "",
        "## Thresholds",
        "",
        f"From {result['threshold_source']}: {fmt(dec['margin'])} x the "
        f"{fmt(1 - dec['false_alarm_rate_per_run'])} quantile of each channel's fault-free "
        f"peak held for the {fmt(dec['dwell_s'])} s dwell after the first "
        f"{fmt(dec['arm_after_s'])} s, never below the floor.",
        "",
    ]
    cal = result["calibration"]
    lines += [
        markdown_table(
            ["channel", "threshold", "largest fault-free peak", "floor"],
            [
                [n, cal["threshold"][n], cal["fault_free_peak_max"][n], cal["floor"][n]]
                for n in cal["threshold"]
            ],
        ),
        "",
    ]
    if not cal["rate_resolvable_with_these_runs"]:
        lines += [
            f"{cal['n_runs']} fault-free records cannot resolve a false-alarm rate of "
            f"{fmt(dec['false_alarm_rate_per_run'])} per record; the threshold rests on the "
            "largest peak and the margin.",
            "",
        ]
    iso = result.get("isolation", {"mode": "thresholds"})
    if iso["mode"] == "hypotheses":
        lines += _hypotheses_section(iso, dec)
    lines += ["## Events", ""]
    if result["events"]:
        lines += [
            markdown_table(
                ["channel", "detected (s)", "cleared (s)", "size"],
                [
                    [e["channel"], e["detected_at"], e["cleared_at"] or "still on", e["size"]]
                    for e in result["events"]
                ],
            ),
            "",
            "Size: the median effectiveness for an actuator, the largest sensor-fault "
            "estimate (output units) for a sensor.",
            "",
        ]
    else:
        lines += ["No alarm.", ""]
    m = result["metrics"]
    if m is not None:
        per = m["channels"]
        lines += [
            "## Against the truth",
            "",
            markdown_table(
                ["channel", "fault windows", "detected", "largest delay (s)", "false alarms"],
                [
                    [n, len(v["windows"]), v["detected"], v["max_delay_s"], v["false_alarms"]]
                    for n, v in per.items()
                ],
            ),
            "",
        ]
    lines += ["![estimates](estimates.png)", "", "![events](events.png)", ""]
    return "\n".join(lines)
