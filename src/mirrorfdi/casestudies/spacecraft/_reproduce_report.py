"""The report of `mirrorfdi reproduce`: its text (the tables, where a target is missed and
why a claim does not hold); its figures are `_reproduce_figures`'."""

import numpy as np

from ._targets import (
    ETA_BAND,
    HEALTHY_SENSOR_BAND,
    SUMMARY_COLUMNS,
    WORST_INTERVAL_S,
    _below,
    _in_healthy_band,
)

#: What happens when in Scenario B, to say where a target is missed.
SCENARIO_B_EVENTS = (
    (0.0, "the start (observer 5 mrad off in attitude)"),
    (10.0, "wheel 3's fault onset"),
    (15.0, "the roll sensor fault's onset"),
    (20.0, "the onsets of wheel 2's and the pitch sensor's faults"),
    (35.0, "wheel 3's recovery"),
    (50.0, "wheel 2's recovery and the end of the roll sensor fault"),
    (55.0, "the end of the pitch sensor fault"),
)


def _num(x, scale: float = 1.0, spec: str = ".3g") -> str:
    """A number for the report's prose; an en dash where the run had no such time."""
    return "–" if x is None else format(x * scale, spec)


def _after_event(t: float) -> str:
    at, what = max((e for e in SCENARIO_B_EVENTS if e[0] <= t), key=lambda e: e[0])
    return f"t = {t:.2f} s, {t - at:.2f} s after {what}"


def _report(metrics, table, methods, seeds, markdown_table) -> str:
    from ._reproduce import DECISIONS

    s = metrics["settings"]
    lines = [
        "# mirrorfdi: the spacecraft case study, reproduced",
        "",
        f"The paper's Scenarios A and B (docs/spacecraft.md), {s['horizon_s']:g} s, methods "
        f"{', '.join(m.upper() for m in methods)} (MD and GD with the learned features); "
        f"without noise and with noise std {s['noise_std']:g} rad and rad/s over {seeds} "
        "seeds (noise rows: medians over the seeds). Decision thresholds calibrated per method "
        f"on {seeds} fault-free noisy runs; the same settings serve every scenario. "
        f"Produced by `mirrorfdi reproduce` (mirrorfdi {metrics['mirrorfdi_version']}) in "
        f"{metrics['wall_s']:.0f} s.",
        "",
        "## Targets (Scenario B, MD)",
        "",
    ]
    rows = [
        [
            r["what"],
            f"{r['rule']} {r['limit']:g}",
            r["clean"],
            "met" if r["clean_met"] else "**not met**",
            r["noise_median"],
            "met" if r["noise_met"] else "**not met**",
        ]
        for r in metrics["targets"]
    ]
    lines.append(markdown_table(["target", "limit", "no noise", "", "noise (median)", ""], rows))
    lines += _target_notes(metrics)
    lines += _other_methods_targets(metrics)
    lines += ["## The paper's claims", ""]
    rows = [
        [
            c["claim"],
            c["scenario"],
            c["condition"],
            c["rule"],
            ", ".join(f"{k} {_num(v)}" for k, v in c["values"].items()),
            "holds" if c["holds"] else "**does not hold**",
        ]
        for c in metrics["claims"]
    ]
    lines.append(markdown_table(["claim", "scenario", "runs", "rule", "values", ""], rows))
    lines += _claim_notes(metrics)
    lines += ["## Metrics", ""]
    header = ["scenario", "method", "runs"] + [c[1] for c in SUMMARY_COLUMNS]
    rows = []
    for (sc_, m, cond), v in table.items():
        rows.append(
            [sc_, m.upper(), cond]
            + [
                None if v[k] is None else (v[k] * f if f != 1 else v[k])
                for k, _, f in SUMMARY_COLUMNS
            ]
        )
    lines.append(markdown_table(header, rows))
    lines += [
        "fa RMSE over all wheels and the whole run; eta err: mean |eta_hat - eta| over the "
        "faulty wheels' windows; eta settle: the slowest faulty wheel's time from its onset "
        f"until eta_hat stays within {ETA_BAND:g} of the truth to the end of the window "
        f"(less its last {DECISIONS['eta_window_s'] + DECISIONS['eta_smooth_s']:g} s, which "
        "a windowed estimate cannot see recover; – where a wheel never settles, with noise in "
        "any seed); leakage: fa_hat of wheels while healthy (RMS; peak after 5 s); "
        "attitude RMSE after 5 s; yaw peak: healthy yaw sensor estimate after 5 s; "
        "roll / pitch fs RMSE over their fault windows; delays, false alarms and missed "
        "detections from the calibrated alarms.",
        "",
        "## Thresholds",
        "",
    ]
    names = list(next(iter(metrics["thresholds"].values()))["threshold"])

    def shown(c, n):  # a threshold the floor set, not the fault-free runs, is starred
        calibrated = c["margin"] * c["fault_free_peak_max"][n]
        return f"{c['threshold'][n]:.3g}" + ("*" if calibrated < c["floor"][n] else "")

    rows = [
        [m.upper()] + [shown(c, n) for n in names] + [c["n_runs"]]
        for m, c in metrics["thresholds"].items()
    ]
    lines.append(markdown_table(["method"] + names + ["runs"], rows))
    d = s["decisions"]
    lines += [
        f"Statistics |1 - eta_hat| per wheel and |fs_hat| (rad) per sensor, eta_hat over "
        f"{d['eta_window_s']:g} s of u and fa_hat averaged over {d['eta_smooth_s']:g} s, and "
        f"held where the wheel's torque RMS over that window is below "
        f"{d['eta_min_excitation_N_m'] * 1e3:g} mN m (a leak of another fault into a barely "
        "used wheel's estimate is not read as a loss); alarm after "
        f"{d['dwell_s']:g} s above, clear after {d['clear_after_s']:g} s below, armed from "
        f"{d['arm_after_s']:g} s; threshold = {d['margin']:g} x the largest fault-free peak "
        f"of the dwell-filtered statistic (with {seeds} calibration runs a per-run "
        f"false-alarm rate of {d['false_alarm_rate_per_run']:g} cannot be resolved: the "
        f"quantile is the largest peak), at least {d['actuator_floor']:g} on the wheels "
        f"and {d['sensor_floor'] * 1e3:g} mrad on the sensors. * the floor, not the "
        "fault-free runs, sets this threshold (their peak times the margin is below it): "
        "the floors are the bands that count as no fault, and a fault-free run stays well "
        "inside them.",
        "",
        "## Events (Scenario B, no noise)",
        "",
    ]
    rows = []
    for m in methods:
        for e in metrics["runs"][f"B-{m}"]["events"]:
            rows.append([m.upper(), e["channel"], e["detected_at"], e["cleared_at"], e["size"]])
    lines.append(
        markdown_table(["method", "channel", "detected at (s)", "cleared at (s)", "size"], rows)
    )
    lines += [
        "size: median eta_hat for a wheel, the largest |fs_hat| (rad, signed) for a sensor.",
        "",
    ]
    md_b, gd_b = metrics["runs"]["B-md"]["summary"], metrics["runs"]["B-gd"]["summary"]
    lines += [
        "## Why GD spreads a one-wheel fault over all four wheels",
        "",
        "The adaptation gradient of wheel j's weights is its features times z_j, where "
        "z = g^T M L r lies in the span of the body-torque directions A^T: it has no "
        "component along the wheels' null direction n = (1, -1, 1, -1)/2 (A n = 0). Along a "
        "feature that every wheel uses, gradient descent moves the four wheels' weights in "
        "proportion to z and so never moves n^T fa_hat. With the actuator features shared "
        "by all wheels, as in the paper, that holds for every feature: GD stays at the "
        "least-norm estimate that fits the outputs, which spreads a one-wheel fault "
        "(n^T fa != 0) over all four wheels. With the own-torque prior of the shipped "
        "observer (`own_torque_only`) each wheel's own torque feature belongs to that wheel "
        "alone, and moves n^T fa_hat at gamma_a sum_j n_j (u_j / u_s)^2 z_j: through the "
        "differences between the wheels' torques, not towards a sparse explanation as such; "
        "the learned features and the constant stay shared and blind to n. The elastic-net "
        "mirror map scales each weight's rate by the inverse of its curvature, which is "
        "large for empty weights and small for grown ones, so MD leaves the null direction "
        "with either features and prefers the sparse explanation. Measured here on "
        "Scenario B without noise: RMS of n^T fa_hat is "
        f"{_num(md_b['null_direction_rms'])} N m for MD and "
        f"{_num(gd_b['null_direction_rms'])} N m for GD, against "
        f"{_num(md_b['true_null_direction_rms'])} N m for the truth (over time, with both "
        "feature choices: the figure of the null direction, below).",
        "",
    ]
    if "shared_features_B_clean" in metrics:
        rows = [
            [label, m.upper()]
            + [_num(v[k], 1e3) for k in ("actuator_fault_rmse", "healthy_wheel_leakage_rms")]
            + [_num(v["eta_mean_abs_error_faulty"]), _num(v["null_direction_rms"], 1e3)]
            for label, runs in (
                (
                    "own torque (shipped)",
                    {m: metrics["runs"][f"B-{m}"]["summary"] for m in ("md", "gd")},
                ),
                ("shared (the paper's)", metrics["shared_features_B_clean"]),
            )
            for m, v in runs.items()
        ]
        lines += [
            "The same Scenario-B run (no noise) with the actuator features shared by every "
            "wheel (`own_torque_only=False`; runs `B-md-shared`, `B-gd-shared`) against the "
            "shipped observer; the rows marked shared are the paper's comparison:",
            "",
            markdown_table(
                [
                    "actuator features",
                    "method",
                    "fa RMSE (mN m)",
                    "leakage RMS (mN m)",
                    "eta error",
                    "RMS n^T fa_hat (mN m)",
                ],
                rows,
            ),
            "",
        ]
    lines += [
        "## Figures",
        "",
    ]
    captions = {
        "state_error": "attitude estimation error per angle, MD vs GD",
        "eta": "effectiveness per wheel against the truth",
        "actuator_faults": "actuator fault estimates per wheel",
        "sensor_faults": "sensor fault estimates per channel",
        "events": "alarm timeline",
        "isolability": "isolability: minimal principal angles along the nominal trajectory",
        "null_direction": "actuator estimates along the wheels' null direction, and the "
        "body-torque error",
    }
    for f in metrics["figures"]:
        stem = f.removesuffix(".png")
        key, _, scen = stem.rpartition("_") if stem != "isolability" else (stem, "", "")
        cap = captions.get(key, stem) + (f" (Scenario {scen})" if scen else "")
        lines += [f"![{cap}]({f})", ""]
    lines += [
        "Every run's raw estimates (`runs/<label>/estimates.npz`, the `mirrorfdi observe` "
        "format), truth (`truth.npz`: x, eta, fa, fs, u, fault windows) and metrics "
        "(`metrics.json`) are in `runs/`; `metrics.json` here holds everything above.",
        "",
    ]
    return "\n".join(lines)


def _other_methods_targets(metrics) -> list[str]:
    """The targets (but the MD / GD ratios) met by each other method on the same runs."""
    from ...metrics import markdown_table

    others = metrics.get("targets_other_methods") or {}
    if not others:
        return []

    def cell(value, met):
        return f"{_num(value)} {'met' if met else '**not met**'}"

    header = ["target", "limit"] + [
        f"{m.upper()} {c}" for m in others for c in ("no noise", "noise")
    ]
    first = next(iter(others.values()))
    rows = []
    for i, row in enumerate(first):
        cells = [row["what"], f"{row['rule']} {row['limit']:g}"]
        for m in others:
            r = others[m][i]
            cells += [cell(r["clean"], r["clean_met"]), cell(r["noise_median"], r["noise_met"])]
        rows.append(cells)
    met = ", ".join(
        f"{m.upper()} {sum(r['clean_met'] for r in rows_m)} / {sum(r['noise_met'] for r in rows_m)}"
        for m, rows_m in others.items()
    )
    return [
        "The same targets for the other methods, on the same runs (met of "
        f"{len(first)} without / with noise: {met}):",
        "",
        markdown_table(header, rows),
        "",
    ]


def _healthy_alarms_elsewhere(metrics) -> str:
    """The other methods' alarms on the healthy wheels in the same run (B, no noise): an
    alarm they share with MD points at the scenario, not at MD's estimator."""
    from ._reproduce import HEALTHY_WHEELS

    healthy = {f"wheel {i + 1}" for i in HEALTHY_WHEELS}
    parts = []
    for key, run in metrics["runs"].items():
        method = key.removeprefix("B-")
        if not key.startswith("B-") or method == "md" or "-" in method:
            continue
        hits = [e for e in run["events"] if e["channel"] in healthy]
        said = ", ".join(f"{e['channel']} at {e['detected_at']:.2f} s" for e in hits)
        parts.append(f"{method.upper()} {said or 'none'}")
    return f" The other methods on the same run: {'; '.join(parts)}." if parts else ""


def _target_notes(metrics) -> list[str]:
    """Where each missed target is missed, on the run without noise."""
    from ._reproduce import DECISIONS, FIRST_FAULT_S

    v = metrics["target_values_per_run"]["B-md"]
    notes = []
    for row in metrics["targets"]:
        if row["clean_met"]:
            continue
        key = row["target"]
        if key == "healthy_wheel_alarms":
            times = "; ".join(_after_event(x) for x in v["healthy_wheel_alarms_at_s"])
            notes.append(f"- {row['what']}: raised at {times}.{_healthy_alarms_elsewhere(metrics)}")
        elif key == "actuator_rmse_md_over_gd" and "actuator_error_share_md" in v:
            notes.append(
                f"- {row['what']}: {_num(v[key])} against {row['rule']} "
                f"{row['limit']:g}. {_concentration(v)}"
            )
        elif key + "_at_s" in v:
            at = _after_event(v[key + "_at_s"])
            torque = ""
            if key + "_torque_rms" in v:
                torque = (
                    f", when the wheel's commanded torque, averaged over "
                    f"{DECISIONS['eta_smooth_s']:g} s as the ratio does, had an RMS of "
                    f"{_num(v[key + '_torque_rms'], 1e3, '.2g')} mN m over the "
                    f"{DECISIONS['eta_window_s']:g} s window (median over the target's "
                    f"samples: {_num(v[key + '_torque_rms_median'], 1e3, '.2g')} mN m)"
                )
            notes.append(
                f"- {row['what']}: {_num(v[key])}, worst at {at}{torque}"
                f"{_outside_band(v, metrics.get('target_values_other_methods_B_clean'), key)}."
            )
        else:
            notes.append(f"- {row['what']}: {_num(v[key])} against {row['rule']} {row['limit']:g}.")
    if not notes:
        return []
    head = "Where the targets are missed (Scenario B, MD, no noise):"
    yaw_missed = any(
        row["target"] == "yaw_peak_after_5s" and not row["clean_met"] for row in metrics["targets"]
    )
    if yaw_missed and v.get("yaw_peak_after_5s_at_s", np.inf) < FIRST_FAULT_S:
        tail = (
            "The healthy yaw sensor estimate stays within "
            f"{_num(v['yaw_peak_after_20s'], 1e3, '.2g')} mrad after 20 s: its peak is the "
            "observer's initial yaw error, absorbed as a yaw "
            '"bias" and leaking away at sigma_s; a constant yaw-sensor bias and a yaw '
            "offset give the same outputs (docs/geometry.md), so only the leak removes it."
        )
        return [head, "", *notes, "", tail, ""]
    return [head, "", *notes, ""]


def _outside_band(v: dict, others: dict | None, key: str) -> str:
    """How long an eta target's estimate was out of its band on the run without noise: MD's
    ``v`` and the ``others`` methods' values on the same run."""
    if key + "_outside_band_s" not in v:
        return ""
    elsewhere = ", ".join(
        f"{m.upper()} {_num(o[key + '_outside_band_s'], 1, '.2g')} s"
        for m, o in (others or {}).items()
        if key + "_outside_band_s" in o
    )
    return (
        f"; out of the {ETA_BAND:g} band for {_num(v[key + '_outside_band_s'], 1, '.2g')} s "
        f"of the target's {_num(v[key + '_span_s'], 1, '.3g')} s"
        + (f" ({elsewhere} on the same run)" if elsewhere else "")
    )


def _concentration(v) -> str:
    """Where MD's actuator-fault error concentrates, from `_actuator_error_concentration`."""
    start = v["actuator_error_worst_interval_from_s"]
    n = v["actuator_error_worst_interval_saturated_wheels"]
    saturated = f" (the commands of {n} wheels reach the torque limit in it)" if n else ""
    return (
        f"{_num(v['actuator_error_share_md'], 100, '.0f')} % of MD's squared actuator-fault "
        f"error (of GD's: {_num(v['actuator_error_share_gd'], 100, '.0f')} %) falls in the "
        f"{WORST_INTERVAL_S:g} s from {_after_event(start)}{saturated}; outside it MD's RMSE "
        f"is {_num(v['actuator_rmse_md_over_gd_outside_it'], 1, '.2f')} times GD's."
    )


def _body_torque_note(v) -> str:
    """Why the state errors differ: the state sees the actuator-fault error only through
    the body torque, and not along the wheels' null direction."""
    ratio = v.get("body_torque_ratio")
    if ratio is None:
        return ""
    return (
        " The state sees the actuator-fault error only through the body torque "
        f"A (fa_hat - fa), and there MD's is {_num(ratio, 1, '.2f')} times GD's (after 5 s); "
        "of the squared error per wheel, the part along the wheels' null direction, which "
        f"moves nothing, is {_num(v['gd_null_direction_share'], 100, '.0f')} % for GD and "
        f"{_num(v['md_null_direction_share'], 100, '.0f')} % for MD."
    )


def _claim_notes(metrics) -> list[str]:
    notes = []
    for c in metrics["claims"]:
        if c["holds"]:
            continue
        v, where = c["values"], f"Scenario {c['scenario']} ({c['condition']})"
        if c["claim"].startswith("similar"):
            side = "lower" if v["ratio"] is not None and v["ratio"] < 1 else "higher"
            notes.append(
                f"- {where}: MD's attitude error is {_num(v['ratio'], 1, '.2f')} times GD's, "
                f"{side} than the band that would count as similar (on the rates, which "
                f"the rule leaves out, {_num(v['rate_ratio'], 1, '.2f')} times)."
                + _body_torque_note(v)
            )
        elif c["claim"].startswith("MD estimates"):
            bad = [
                name
                for name, (a, b) in {
                    "actuator-fault RMSE": (v["md_rmse"], v["gd_rmse"]),
                    "eta error": (v["md_eta_error"], v["gd_eta_error"]),
                }.items()
                if not a < b
            ]
            note = f"- {where}: MD is not below GD on {' and '.join(bad)}."
            shared = metrics.get("shared_features_B_clean")
            if c["scenario"] == "B" and shared and "actuator-fault RMSE" in bad:
                ratio = shared["md"]["actuator_fault_rmse"] / shared["gd"]["actuator_fault_rmse"]
                note += (
                    " With each wheel on its own torque GD moves along the wheels' null "
                    "direction too; with the actuator features shared by every wheel, as in "
                    f"the paper, MD's actuator-fault RMSE on B without noise is "
                    f"{_num(ratio, 1, '.2f')} times GD's (see why GD spreads a one-wheel "
                    "fault, below)."
                )
            if c["scenario"] == "B" and c["condition"] == "clean":
                v_b = metrics["target_values_per_run"].get("B-md", {})
                if "actuator_error_share_md" in v_b and "actuator-fault RMSE" in bad:
                    note += " Where MD's error concentrates: see the targets above."
            notes.append(note)
        else:
            why = []
            if not _in_healthy_band(v["md"]):
                why.append(f"above {HEALTHY_SENSOR_BAND * 1e3:g} mrad")
            if not _below(v["md"], v["gd"]):
                why.append(f"not below GD's {_num(v['gd'], 1e3, '.2f')} mrad")
            notes.append(
                f"- {where}: MD's peak {_num(v['md'], 1e3, '.2f')} mrad, at "
                f"{_after_event(v['md_peak_at_s'])}, is {' and '.join(why)}; "
                f"after 20 s MD stays within {_num(v['md_after_20s'], 1e3, '.2f')} mrad and GD "
                f"within {_num(v['gd_after_20s'], 1e3, '.2f')} mrad."
            )
    return (["Why a claim does not hold:", "", *notes, ""]) if notes else []
