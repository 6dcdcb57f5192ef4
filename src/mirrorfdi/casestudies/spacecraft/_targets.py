"""Our Scenario-B targets and the paper's claims, each checked from the numbers of the
runs: the values a target is stated on (`targets_of_run`), the rule and limit it is held
to (`TARGET_RULES`), and the claims on the per-run summaries (`claims`)."""

import numpy as np

#: rad: how near zero a healthy sensor's estimate is held (the yaw target and claim, and
#: the least sensor threshold).
HEALTHY_SENSOR_BAND = 2e-3
#: How near its truth an effectiveness estimate is held by the targets (and how near 1 a
#: healthy wheel's).
ETA_BAND = 0.05


def targets_of_run(
    r: dict, ev: dict, gd_ev: dict | None, gd_run: dict | None = None
) -> dict[str, float | None]:
    """The values our Scenario-B targets are stated on, for one MD run (``gd_ev``
    and ``gd_run``: GD's evaluation and arrays on the same run, for the MD / GD ratios)."""
    from ...decisions import excitation
    from ._reproduce import (
        EXCITATION_SETTINGS,
        FAULTY_SENSORS,
        FAULTY_WHEELS,
        FIRST_FAULT_S,
        HEALTHY_WHEELS,
        SETTLE_S,
        _peak,
        _ratio,
        _rms,
    )

    t = r["t"]
    out = {}

    def worst(key, values, where):
        out[key] = _peak(values[where])
        if where.any():  # when it happened: the report relates it to the scenario's events
            out[key + "_at_s"] = float(t[where][np.argmax(np.abs(values[where]))])

    # the commanded torque's RMS over the eta window ending at each sample, what the ratio
    # divides by: how much it had to go on (the report compares the worst moment's with
    # the median over the target's own samples); runs saved before it was recorded lack it
    torque_rms = (
        r["excitation"] if "excitation" in r else excitation(t, r["u"], **EXCITATION_SETTINGS)
    )

    def eta_worst(key, i, values, where):
        worst(key, values, where)
        if key + "_at_s" in out:
            k = int(np.searchsorted(t, out[key + "_at_s"]))
            out[key + "_torque_rms"] = float(torque_rms[k, i])
            out[key + "_torque_rms_median"] = float(np.median(torque_rms[where, i]))
        # a peak can be a blip or the whole window: how long the estimate was out of band
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
        out[key + "_outside_band_s"] = dt * int(np.sum(np.abs(values[where]) > ETA_BAND))
        out[key + "_span_s"] = dt * int(np.sum(where))

    for i, (a, b) in FAULTY_WHEELS.items():
        w = (t >= a + SETTLE_S) & (t <= b)
        eta_worst(f"eta_w{i + 1}_max_error_from_5s", i, (r["eta_hat"] - r["eta"])[:, i], w)
    for i in HEALTHY_WHEELS:
        key = f"eta_w{i + 1}_max_deviation_after_5s"
        eta_worst(key, i, r["eta_hat"][:, i] - 1, t >= SETTLE_S)
    healthy = {f"wheel {i + 1}" for i in HEALTHY_WHEELS}
    alarms = [e["detected_at"] for e in ev["events"] if e["channel"] in healthy]
    out["healthy_wheel_alarms"] = len(alarms)
    out["healthy_wheel_alarms_at_s"] = alarms
    for j, (a, b) in FAULTY_SENSORS.items():
        w = (t >= a) & (t <= b)
        err, rms = _rms(r["fs_hat"][w, j] - r["fs"][w, j]), _rms(r["fs"][w, j])
        out[f"fs_{'rp'[j]}_rmse_over_fault_rms"] = None if err is None else err / rms
    worst("yaw_peak_after_5s", r["fs_hat"][:, 2], t >= SETTLE_S)
    out["yaw_peak_after_20s"] = _peak(r["fs_hat"][t >= 20.0, 2])
    first = ev["summary"]["first_alarm_s"]
    out["alarms_before_first_fault"] = int(first is not None and first < FIRST_FAULT_S)
    delays = [m["max_delay_s"] for m in ev["detection"]["channels"].values() if m["windows"]]
    out["max_detection_delay_s"] = (
        None if any(d is None for d in delays) else max(delays, default=None)
    )
    out["missed_detections"] = ev["detection"]["missed"]
    if gd_ev is not None:
        s, g = ev["summary"], gd_ev["summary"]
        out["actuator_rmse_md_over_gd"] = _ratio(s["actuator_fault_rmse"], g["actuator_fault_rmse"])
        out["leakage_md_over_gd"] = _ratio(
            s["healthy_wheel_leakage_rms"], g["healthy_wheel_leakage_rms"]
        )
    if gd_run is not None:
        out.update(_actuator_error_concentration(t, r, gd_run))
    return out


#: s: the interval over which the report looks for a transient that dominates an RMSE
WORST_INTERVAL_S = 1.0


def _actuator_error_concentration(t, md: dict, gd: dict) -> dict[str, float | int | None]:
    """Where MD's squared actuator-fault error concentrates (the `WORST_INTERVAL_S` that
    holds most of it), how much of GD's falls there, and the RMSE ratio outside it."""
    from ...metrics import worst_interval
    from . import MAX_WHEEL_TORQUE
    from ._reproduce import _ratio

    md_e2, gd_e2 = (np.sum((run["fa_hat"] - run["fa"]) ** 2, axis=1) for run in (md, gd))
    start, share, inside = worst_interval(t, md_e2, WORST_INTERVAL_S)
    limit = MAX_WHEEL_TORQUE * (1.0 - 1e-9)
    outside = _ratio(md_e2[~inside].sum(), gd_e2[~inside].sum()) if (~inside).any() else None
    return {
        "actuator_error_worst_interval_from_s": start,
        # how many wheels' commands reach the torque limit in it
        "actuator_error_worst_interval_saturated_wheels": int(
            np.sum(np.any(np.abs(md["u"][inside]) >= limit, axis=0))
        ),
        "actuator_error_share_md": share,
        "actuator_error_share_gd": _ratio(float(gd_e2[inside].sum()), float(gd_e2.sum())),
        "actuator_rmse_md_over_gd_outside_it": None if outside is None else float(np.sqrt(outside)),
    }


#: (key, rule, limit) of each target; rule "le": value <= limit.
TARGET_RULES = [
    ("eta_w2_max_error_from_5s", "le", ETA_BAND, "wheel 2: |eta_hat - eta| from 5 s after onset"),
    ("eta_w3_max_error_from_5s", "le", ETA_BAND, "wheel 3: |eta_hat - eta| from 5 s after onset"),
    ("eta_w1_max_deviation_after_5s", "le", ETA_BAND, "wheel 1: |eta_hat - 1| after 5 s"),
    ("eta_w4_max_deviation_after_5s", "le", ETA_BAND, "wheel 4: |eta_hat - 1| after 5 s"),
    ("healthy_wheel_alarms", "le", 0, "alarms on wheels 1 and 4"),
    ("fs_r_rmse_over_fault_rms", "le", 0.2, "roll sensor: RMSE / fault RMS over its window"),
    ("fs_p_rmse_over_fault_rms", "le", 0.2, "pitch sensor: RMSE / fault RMS over its window"),
    (
        "yaw_peak_after_5s",
        "le",
        HEALTHY_SENSOR_BAND,
        "healthy yaw sensor: peak |fs_hat| after 5 s (rad)",
    ),
    ("alarms_before_first_fault", "le", 0, "alarms before the first fault (10 s)"),
    ("max_detection_delay_s", "le", 3.0, "largest detection delay over faulty channels (s)"),
    ("missed_detections", "le", 0, "missed fault windows"),
    ("actuator_rmse_md_over_gd", "lt", 1.0, "actuator fault RMSE, MD / GD"),
    ("leakage_md_over_gd", "lt", 1.0, "leakage RMS of the wheels while healthy, MD / GD"),
]


#: Targets that compare MD with GD, stated for MD only.
RATIO_TARGETS = ("actuator_rmse_md_over_gd", "leakage_md_over_gd")


def _met(value, rule, limit):
    if value is None:
        return False
    return value <= limit if rule == "le" else value < limit


def check_targets(clean: dict, noisy: list[dict]) -> list[dict]:
    rows = []
    for key, rule, limit, what in TARGET_RULES:
        v = clean.get(key)
        values = [n.get(key) for n in noisy]
        med = None if not values or any(x is None for x in values) else float(np.median(values))
        rows.append(
            {
                "target": key,
                "what": what,
                "limit": limit,
                "rule": "<=" if rule == "le" else "<",
                "clean": v,
                "clean_met": _met(v, rule, limit),
                "noise_median": med,
                "noise_met": _met(med, rule, limit),
            }
        )
    return rows


def _median(values):
    """The median over the seeds, None if any seed has no value (a seed that missed a fault
    must not drop out of its delay's median)."""
    return None if not values or any(v is None for v in values) else float(np.median(values))


def _below(a, b) -> bool:
    """a < b, and false when either is missing (a claim cannot hold on no data)."""
    return a is not None and b is not None and bool(a < b)


def _in_healthy_band(peak) -> bool:
    return _below(peak, HEALTHY_SENSOR_BAND * (1 + 1e-12))  # the limit itself is inside


def claims(table: dict) -> list[dict]:
    """The paper's three claims, checked on the clean runs and on the noise median.

    ``table[(scenario, method, "clean"|"noise")]`` is a run summary (medians for noise)."""
    from ._reproduce import _ratio

    out = []
    for cond in ("clean", "noise"):
        for s in ("A", "B"):
            md, gd = table.get((s, "md", cond)), table.get((s, "gd", cond))
            if md is None or gd is None:
                continue
            ratio = _ratio(md["attitude_rmse"], gd["attitude_rmse"])
            out.append(
                {
                    "claim": "similar state error for MD and GD",
                    "scenario": s,
                    "condition": cond,
                    "rule": "attitude RMSE ratio MD/GD within [0.8, 1.25]",
                    "values": {
                        "md": md["attitude_rmse"],
                        "gd": gd["attitude_rmse"],
                        "ratio": ratio,
                        # not in the rule (the paper's figure compares the angles), shown
                        # because the rates are part of the state too
                        "rate_ratio": _ratio(md["rate_rmse"], gd["rate_rmse"]),
                        # why (also not in the rule): the state sees the actuator-fault
                        # error only through the body torque
                        "body_torque_ratio": _ratio(
                            md["body_torque_error_rms"], gd["body_torque_error_rms"]
                        ),
                        "md_null_direction_share": md["null_direction_error_share"],
                        "gd_null_direction_share": gd["null_direction_error_share"],
                    },
                    "holds": ratio is not None and bool(0.8 <= ratio <= 1.25),
                }
            )
            out.append(
                {
                    "claim": "MD estimates actuator faults more accurately",
                    "scenario": s,
                    "condition": cond,
                    "rule": "MD below GD on actuator-fault RMSE and on mean eta error of the "
                    "faulty wheels",
                    "values": {
                        "md_rmse": md["actuator_fault_rmse"],
                        "gd_rmse": gd["actuator_fault_rmse"],
                        "md_eta_error": md["eta_mean_abs_error_faulty"],
                        "gd_eta_error": gd["eta_mean_abs_error_faulty"],
                    },
                    "holds": _below(md["actuator_fault_rmse"], gd["actuator_fault_rmse"])
                    and _below(md["eta_mean_abs_error_faulty"], gd["eta_mean_abs_error_faulty"]),
                }
            )
            if s == "B":
                out.append(
                    {
                        "claim": "MD keeps the healthy yaw sensor channel near zero, GD drifts",
                        "scenario": s,
                        "condition": cond,
                        "rule": "peak |fs_hat yaw| after 5 s: MD <= 2 mrad and below GD",
                        "values": {
                            "md": md["yaw_sensor_peak_after_5s"],
                            "gd": gd["yaw_sensor_peak_after_5s"],
                            "md_peak_at_s": md["yaw_sensor_peak_at_s"],
                            "md_after_20s": md["yaw_sensor_peak_after_20s"],
                            "gd_after_20s": gd["yaw_sensor_peak_after_20s"],
                        },
                        "holds": _in_healthy_band(md["yaw_sensor_peak_after_5s"])
                        and _below(md["yaw_sensor_peak_after_5s"], gd["yaw_sensor_peak_after_5s"]),
                    }
                )
    return out


SUMMARY_COLUMNS = [
    ("actuator_fault_rmse", "fa RMSE (mN m)", 1e3),
    ("eta_mean_abs_error_faulty", "eta err faulty", 1.0),
    ("eta_settle_s", "eta settle (s)", 1.0),
    ("healthy_wheel_leakage_rms", "leak RMS (mN m)", 1e3),
    ("healthy_wheel_leakage_peak", "leak peak (mN m)", 1e3),
    ("attitude_rmse", "attitude RMSE (mrad)", 1e3),
    ("yaw_sensor_peak_after_5s", "yaw peak (mrad)", 1e3),
    ("fs_roll_rmse", "roll fs RMSE (mrad)", 1e3),
    ("fs_pitch_rmse", "pitch fs RMSE (mrad)", 1e3),
    ("max_delay_s", "max delay (s)", 1.0),
    ("false_alarms", "false alarms", 1),
    ("missed", "missed", 1),
]


def _flat_summary(ev: dict) -> dict:
    s = dict(ev["summary"])
    sensors = ev["estimation"]["sensors"]
    s["fs_roll_rmse"] = sensors["roll"]["rmse_fault"]
    s["fs_pitch_rmse"] = sensors["pitch"]["rmse_fault"]
    delays = [m["max_delay_s"] for m in ev["detection"]["channels"].values() if m["windows"]]
    s["max_delay_s"] = None if not delays or None in delays else max(delays)
    # the slowest faulty wheel's time to the band, None where one never settles
    settle = [
        m[f"eta_time_to_band_{ETA_BAND:g}_s"]
        for m in ev["estimation"]["actuators"].values()
        if m["fault_time_s"] > 0
    ]
    s["eta_settle_s"] = None if not settle or None in settle else max(settle)
    s["false_alarms"] = ev["detection"]["false_alarms"]
    s["missed"] = ev["detection"]["missed"]
    return s
