"""Telemetry files, the diagnosis of recorded data, and the reproduction's bookkeeping."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.csv
import pyarrow.parquet
import pytest
from typer.testing import CliRunner

from helpers import cli_said
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.casestudies.spacecraft import _reproduce as rep
from mirrorfdi.cli._app import app
from mirrorfdi.decisions import effectiveness, excitation
from mirrorfdi.observers import ESTIMATE_ARRAYS, read_telemetry, telemetry_columns

runner = CliRunner()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Scenario B with noise over 20 s, recorded at 1 kHz (npz) and every 10 ms (CSV)."""
    folder = tmp_path_factory.mktemp("telemetry")
    traj = sc.run_scenario("B", horizon=20.0, noise_std=1e-4, seed=3).trajectory
    arrays = traj.arrays()
    np.savez(folder / "b.npz", **arrays)
    system = sc.Spacecraft()
    outputs, inputs = telemetry_columns(system)
    pick = slice(None, None, 10)
    columns = {"t": arrays["t"][pick]}
    columns |= {c: arrays["y"][pick, i] for i, c in enumerate(outputs)}
    columns |= {c: arrays["u_cmd"][pick, i] for i, c in enumerate(inputs)}
    columns["note"] = np.zeros(len(columns["t"]))  # extra columns are ignored
    table = pa.table(columns)
    pyarrow.csv.write_csv(table, folder / "b.csv")
    pyarrow.parquet.write_table(table, folder / "b.parquet")
    return folder, arrays, columns


def test_the_three_formats_read_the_same_samples(recorded):
    folder, arrays, columns = recorded
    system = sc.Spacecraft()
    npz = read_telemetry(folder / "b.npz", system)
    np.testing.assert_array_equal(npz.y, arrays["y"])
    assert npz.input_kind == "u_cmd" and npz.truth is not None
    csv = read_telemetry(folder / "b.csv", system)
    parquet = read_telemetry(folder / "b.parquet", system)
    # CSV holds decimal text: pyarrow writes shortest round-trip digits, so equality holds
    for tel in (csv, parquet):
        np.testing.assert_array_equal(tel.t, columns["t"])
        np.testing.assert_array_equal(tel.y, arrays["y"][::10])
        np.testing.assert_array_equal(tel.u, arrays["u_cmd"][::10])
        assert tel.sample_step == pytest.approx(0.01, rel=1e-12)


def _write(folder, name, columns):
    pyarrow.csv.write_csv(pa.table(columns), folder / name)
    return folder / name


def test_bad_telemetry_is_refused_naming_what_is_wrong(recorded, tmp_path):
    _, _, columns = recorded
    system = sc.Spacecraft()
    no_yaw = {k: v for k, v in columns.items() if k != "yaw"}
    with pytest.raises(ValueError, match=r"lacks the columns \['yaw'\]"):
        read_telemetry(_write(tmp_path, "a.csv", no_yaw), system)
    back = dict(columns, t=columns["t"].copy())
    back["t"][50] = back["t"][48]
    with pytest.raises(ValueError, match=r"time must increase, but t\[50\]"):
        read_telemetry(_write(tmp_path, "b.csv", back), system)
    gap = dict(columns, roll=columns["roll"].copy())
    gap["roll"][100:250] = np.nan  # 1.5 s
    with pytest.raises(ValueError, match="150 missing rows from t = 1 s span 1.51 s"):
        read_telemetry(_write(tmp_path, "c.csv", gap), system)
    short = dict(columns, roll=columns["roll"].copy())
    short["roll"][100:120] = np.nan
    tel = read_telemetry(_write(tmp_path, "d.csv", short), system)
    assert tel.missing.sum() == 20 and tel.missing[100:120].all()
    with pytest.raises(ValueError, match="expected a .npz, .csv or .parquet"):
        (tmp_path / "e.txt").write_text("t\n0\n")
        read_telemetry(tmp_path / "e.txt", system)
    with pytest.raises(ValueError, match="does not exist"):
        read_telemetry(tmp_path / "none.csv", system)


def test_broken_files_odd_columns_and_dropped_rows_are_named(recorded, tmp_path):
    folder, arrays, columns = recorded
    system = sc.Spacecraft()
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="cannot read telemetry .*empty.npz as .npz"):
        read_telemetry(tmp_path / "empty.npz", system)
    (tmp_path / "cut.npz").write_bytes((folder / "b.npz").read_bytes()[:5000])
    with pytest.raises(ValueError, match="cannot read telemetry .*cut.npz as .npz"):
        read_telemetry(tmp_path / "cut.npz", system)
    # arrays the reader does not use may be anything; the ones it uses must be numbers
    np.savez(tmp_path / "extra.npz", **arrays, names=np.array(["roll", "pitch"]))
    assert read_telemetry(tmp_path / "extra.npz", system).y.shape == arrays["y"].shape
    np.savez(tmp_path / "text.npz", **dict(arrays, y=np.full(arrays["y"].shape, "a")))
    with pytest.raises(ValueError, match="array 'y' is not numeric"):
        read_telemetry(tmp_path / "text.npz", system)
    names = list(columns)
    twice = pa.Table.from_arrays([pa.array(columns[c]) for c in names + ["roll"]], names + ["roll"])
    pyarrow.csv.write_csv(twice, tmp_path / "twice.csv")
    with pytest.raises(ValueError, match=r"the columns \['roll'\] appear more than once"):
        read_telemetry(tmp_path / "twice.csv", system)
    # a dropped row is named as such by the reader, with the file, not as a wrong rate
    dropped = {k: np.delete(v, 300) for k, v in columns.items()}
    with pytest.raises(ValueError, match=r"dropped.csv must be at a fixed sample rate.*t\[300\] - "
                       r"t\[299\] = 0.02 s \(2 steps\)"):  # fmt: skip
        read_telemetry(_write(tmp_path, "dropped.csv", dropped), system)
    # single-precision time is on the grid it meant, within its own rounding
    single = pa.table(dict(columns, t=columns["t"].astype(np.float32)))
    pyarrow.parquet.write_table(single, tmp_path / "t32.parquet")
    tel = read_telemetry(tmp_path / "t32.parquet", system)
    np.testing.assert_allclose(tel.t, columns["t"], rtol=0, atol=1e-6)
    assert tel.sample_step == pytest.approx(0.01, rel=1e-7)
    # a timestamp column is not seconds
    stamps = pa.table(
        dict(columns, t=pa.array((columns["t"] * 1e6).astype("int64"), pa.timestamp("us")))
    )
    pyarrow.parquet.write_table(stamps, tmp_path / "stamps.parquet")
    with pytest.raises(ValueError, match="t must hold seconds as numbers"):
        read_telemetry(tmp_path / "stamps.parquet", system)


def test_diagnose_refuses_degrees_short_files_and_a_file_as_output_before_any_work(
    recorded, tmp_path
):
    folder, _, columns = recorded
    degrees = _write(tmp_path, "deg.csv", dict(columns, roll=np.degrees(columns["roll"]) + 200))
    for args, message in (
        ([str(degrees), "--out", str(tmp_path / "o")], "beyond pi rad; the angles must be in rad"),
        ([str(_write(tmp_path, "short.csv", {k: v[:300] for k, v in columns.items()})),
          "--out", str(tmp_path / "o")], "is too short: its 300 rows span 2.99 s, and "
         "alarms are armed only after the first 5 s"),
        ([str(_write(tmp_path, "two.csv", {k: v[:2] for k, v in columns.items()})),
          "--out", str(tmp_path / "o")], "is too short: its 2 rows span 0.01 s"),
        ([str(_write(tmp_path, "one.csv", {k: v[:1] for k, v in columns.items()})),
          "--out", str(tmp_path / "o")], "has one data row: at least two are needed"),
        ([str(_write(tmp_path, "none.csv", {k: v[:0] for k, v in columns.items()})),
          "--out", str(tmp_path / "o")], "has no data rows (a header with the columns"),
        ([str(_write(tmp_path, "fifth.csv", dict(columns, u_wheel_5=columns["u_wheel_1"]))),
          "--out", str(tmp_path / "o")], "has the column 'u_wheel_5', an input the model "
         "does not have (its inputs: u_wheel_1, u_wheel_2, u_wheel_3, u_wheel_4)"),
        ([str(folder / "b.csv"), "--out", str(folder / "b.npz")], "exists and is not a folder"),
        ([str(folder / "b.csv"), "--out", str(tmp_path / "o"), "--calibration-runs", "0"],
         "'--calibration-runs': Input should be greater than or equal to 1"),
    ):  # fmt: skip
        result = runner.invoke(app, ["diagnose", *args])
        assert result.exit_code != 0
        assert message in cli_said(result), result.output
    assert not (tmp_path / "o").exists()  # nothing was started


def test_diagnose_finds_the_first_faults_of_scenario_b_in_a_csv(recorded, tmp_path):
    folder, _, _ = recorded
    out = tmp_path / "diag"
    result = runner.invoke(
        app,
        ["diagnose", str(folder / "b.csv"), "--out", str(out), "--calibration-runs", "1"],
    )
    assert result.exit_code == 0, result.output
    diag = json.loads((out / "diagnosis.json").read_text())
    assert diag["sample_rate_hz"] == pytest.approx(100.0)
    # by 20 s wheel 3 (from 10 s), the roll sensor (from 15 s) and the pitch sensor (from
    # 20 s, one sample) are faulty: the first two must be found, and nothing before 10 s
    assert {"wheel 3", "roll"} <= set(diag["isolated"])
    assert diag["first_alarm_s"] >= 10.0
    first = {e["channel"]: e["detected_at"] for e in reversed(diag["events"])}
    assert 10.0 < first["wheel 3"] < 13.0 and 15.0 < first["roll"] < 18.0
    assert {"report.md", "estimates.npz", "estimates.png", "events.png"} <= {
        p.name for p in out.iterdir()
    }
    # each wheel's excitation (what its eta_hat divides by) is saved, and an actuator event
    # names it at the moment its alarm rose
    est = np.load(out / "estimates.npz")
    u = read_telemetry(folder / "b.csv", sc.Spacecraft()).u
    np.testing.assert_allclose(
        est["excitation"], excitation(est["t"], u, **rep.EXCITATION_SETTINGS)
    )
    for e in diag["events"]:
        torque = e["torque_rms_at_detection_N_m"]
        if e["kind"] == "sensor":
            assert torque is None
        else:
            k = int(np.argmin(np.abs(est["t"] - e["detected_at"])))
            j = sc.Spacecraft().actuator_fault_names.index(e["channel"])
            assert torque == pytest.approx(est["excitation"][k, j])
    assert "torque RMS (mN m)" in (out / "report.md").read_text()
    # thresholds from a reproduce metrics.json give the same decisions as the same numbers
    saved = tmp_path / "metrics.json"
    saved.write_text(json.dumps({"thresholds": {"md": {"threshold": diag["thresholds"]}}}))
    again = runner.invoke(
        app,
        [
            "diagnose",
            str(folder / "b.csv"),
            "--out",
            str(tmp_path / "d2"),
            "--thresholds",
            str(saved),
        ],
    )
    assert again.exit_code == 0, again.output
    diag2 = json.loads((tmp_path / "d2" / "diagnosis.json").read_text())
    assert diag2["events"] == diag["events"]
    # an npz with the simulation's truth is also scored against it
    scored = runner.invoke(
        app,
        [
            "diagnose",
            str(folder / "b.npz"),
            "--out",
            str(tmp_path / "d4"),
            "--thresholds",
            str(saved),
        ],
    )
    assert scored.exit_code == 0, scored.output
    metrics = json.loads((tmp_path / "d4" / "diagnosis.json").read_text())["metrics"]
    assert metrics["detection"]["channels"]["wheel 3"]["detected"] == 1
    assert metrics["estimation"]["actuators"]["wheel 3"]["rmse_fault"] > 0
    bad = runner.invoke(
        app,
        [
            "diagnose",
            str(folder / "b.csv"),
            "--out",
            str(tmp_path / "d3"),
            "--thresholds",
            str(saved),
            "--method",
            "gd",
        ],
    )
    assert bad.exit_code != 0 and "no thresholds for method 'gd'" in str(bad.exception)


def test_targets_take_the_median_over_seeds_and_compare_with_the_limit():
    clean = {k: 0.0 for k, *_ in rep.TARGET_RULES}
    noisy = [dict(clean, eta_w2_max_error_from_5s=v) for v in (0.01, 0.2, 0.04)]
    rows = {r["target"]: r for r in rep.check_targets(clean, noisy)}
    w2 = rows["eta_w2_max_error_from_5s"]
    assert w2["noise_median"] == 0.04 and w2["noise_met"] and w2["clean_met"]
    # strict rules fail at the limit, and a missing value never meets a target
    assert rows["actuator_rmse_md_over_gd"]["clean_met"]
    assert rep._met(0.0, "lt", 1.0) and not rep._met(1.0, "lt", 1.0)
    assert not rep._met(None, "le", 1.0)


def test_the_report_says_why_the_yaw_claim_fails_from_its_own_numbers():
    def note(md, gd, at):
        values = dict(md=md, gd=gd, md_peak_at_s=at, md_after_20s=md, gd_after_20s=gd)
        claim = {"claim": "MD keeps the healthy yaw sensor channel near zero, GD drifts"}
        claim.update(scenario="B", condition="clean", values=values, holds=False)
        return "\n".join(rep._claim_notes({"claims": [claim]}))

    below_limit_above_gd = note(0.9e-3, 0.2e-3, 53.2)
    assert "not below GD's 0.20 mrad" in below_limit_above_gd
    assert "above 2 mrad" not in below_limit_above_gd
    assert "t = 53.20 s, 3.20 s after wheel 2's recovery" in below_limit_above_gd
    start = note(3.2e-3, 4.3e-3, 5.0)
    assert "above 2 mrad" in start and "not below" not in start and "the start" in start


def test_the_yaw_note_explains_the_start_only_when_the_target_is_missed_there():
    def tail(met, at):
        values = {
            "yaw_peak_after_5s": 3e-3,
            "yaw_peak_after_5s_at_s": at,
            "yaw_peak_after_20s": 1e-4,
        }
        row = {"target": "yaw_peak_after_5s", "clean_met": met, "what": "yaw", "rule": "le"}
        metrics = {"target_values_per_run": {"B-md": values}, "targets": [row]}
        return "\n".join(rep._target_notes(metrics))

    assert "initial yaw error" in tail(False, 5.0)
    assert "initial yaw error" not in tail(False, 30.0) and "t = 30.00 s" in tail(False, 30.0)
    assert tail(True, 5.0) == ""


def test_eta_settle_is_the_slowest_faulty_wheel_and_missing_if_one_never_settles():
    def ev(times_and_faults):
        key = f"eta_time_to_band_{rep.ETA_BAND:g}_s"
        wheels = {
            f"wheel {i + 1}": {key: time, "fault_time_s": fault, "rmse_fault": None}
            for i, (time, fault) in enumerate(times_and_faults)
        }
        sensors = {name: {"rmse_fault": None} for name in ("roll", "pitch")}
        return {
            "summary": {},
            "estimation": {"actuators": wheels, "sensors": sensors},
            "detection": {"channels": {}, "false_alarms": 0, "missed": 0},
        }

    for wheels, expected in (
        ([(None, 0.0), (3.47, 30.0), (5.27, 25.0), (None, 0.0)], 5.27),  # healthy ones: None
        ([(None, 0.0), (3.47, 30.0), (None, 25.0), (None, 0.0)], None),  # one never settles
        ([(None, 0.0), (0.0, 0.0)], None),  # no faulty wheel: nothing to settle
    ):
        assert rep._flat_summary(ev(wheels))["eta_settle_s"] == expected


def test_the_notes_on_misses_give_their_numbers_in_the_report_units():
    values = {
        "eta_w4_max_deviation_after_5s": 0.112,
        "eta_w4_max_deviation_after_5s_at_s": 14.69,
        "eta_w4_max_deviation_after_5s_torque_rms": 0.88e-3,  # N m
        "eta_w4_max_deviation_after_5s_torque_rms_median": 23e-3,
        "eta_w4_max_deviation_after_5s_outside_band_s": 1.66,
        "eta_w4_max_deviation_after_5s_span_s": 55.0,
        "actuator_rmse_md_over_gd": 1.1,
        "actuator_error_worst_interval_from_s": 20.0,
        "actuator_error_worst_interval_saturated_wheels": 4,
        "actuator_error_share_md": 0.812,
        "actuator_error_share_gd": 0.422,
        "actuator_rmse_md_over_gd_outside_it": None,  # nothing outside: no ratio, no crash
    }
    rows = [
        {"target": "eta_w4_max_deviation_after_5s", "what": "wheel 4", "rule": "<=", "limit": 0.05},
        {"target": "actuator_rmse_md_over_gd", "what": "ratio", "rule": "<", "limit": 1.0},
    ]
    metrics = {
        "target_values_per_run": {"B-md": values},
        "targets": [dict(r, clean_met=False) for r in rows],
        "target_values_other_methods_B_clean": {
            "gd": {"eta_w4_max_deviation_after_5s_outside_band_s": 10.64},
            "ukf": {},  # a method without the value is left out, not shown as a dash
        },
    }
    text = "\n".join(rep._target_notes(metrics))
    assert (
        "; out of the 0.05 band for 1.7 s of the target's 55 s (GD 11 s on the same run)." in text
    )
    assert (
        "RMS of 0.88 mN m over the 4 s window (median over the target's samples: 23 mN m)" in text
    )
    assert "t = 14.69 s, 4.69 s after wheel 3's fault onset" in text
    assert "1.1 against < 1. 81 % of MD's squared actuator-fault error (of GD's: 42 %)" in text
    assert "the commands of 4 wheels reach the torque limit" in text and "is – times" in text
    claim = {"claim": "similar state error for MD and GD", "scenario": "A", "condition": "clean"}
    claim["values"] = dict(
        ratio=1.51,
        rate_ratio=3.57,
        body_torque_ratio=2.13,
        md_null_direction_share=0.31,
        gd_null_direction_share=0.95,
    )
    text = "\n".join(rep._claim_notes({"claims": [dict(claim, holds=False)]}))
    assert "1.51 times GD's, higher than the band" in text and "3.57 times" in text
    assert "there MD's is 2.13 times GD's" in text and "is 95 % for GD and 31 % for MD" in text
    # a claim with nothing to compare (GD's error zero) neither holds nor crashes the report
    table = {(s, m, c): None for s in "AB" for m in ("md", "gd") for c in ("clean", "noise")}
    summary = {
        k: 0.0
        for k in (
            "attitude_rmse",
            "rate_rmse",
            "body_torque_error_rms",
            "null_direction_error_share",
            "actuator_fault_rmse",
            "eta_mean_abs_error_faulty",
            "yaw_sensor_peak_after_5s",
            "yaw_sensor_peak_at_s",
            "yaw_sensor_peak_after_20s",
        )
    }
    table[("A", "md", "clean")] = table[("A", "gd", "clean")] = summary
    similar = next(c for c in rep.claims(table) if c["claim"].startswith("similar"))
    assert similar["values"]["ratio"] is None and not similar["holds"]
    assert "is – times GD's" in "\n".join(rep._claim_notes({"claims": [similar]}))


@pytest.mark.early
def test_reproduce_writes_every_run_and_the_report(tmp_path):
    out = tmp_path / "demo"
    result = runner.invoke(
        app,
        ["reproduce", "--out", str(out), "--horizon", "12", "--seeds", "1", "--methods", "md,gd"],
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    labels = {
        "nominal-md-noise-1000",
        "nominal-gd-noise-1000",
        "A-md",
        "A-md-noise-0",
        "B-md",
        "B-md-noise-0",
        "A-gd",
        "A-gd-noise-0",
        "B-gd",
        "B-gd-noise-0",
        "B-md-shared",
        "B-gd-shared",
    }
    assert set(metrics["runs"]) == labels
    for label in labels:
        est = np.load(out / "runs" / label / "estimates.npz")
        truth = np.load(out / "runs" / label / "truth.npz")
        assert set(ESTIMATE_ARRAYS) | {"eta_hat", "excitation"} <= set(est.files)
        assert {"eta", "fa", "fs"} <= set(truth.files)
        assert est["fa_hat"].shape == truth["fa"].shape == (1201, 4)
    # recompute one figure's numbers from the raw files: the healthy-wheel leakage of B-md
    est, truth = (np.load(out / "runs" / "B-md" / f) for f in ("estimates.npz", "truth.npz"))
    healthy = ~truth["fa_active"]
    leak = np.sqrt(np.mean(est["fa_hat"][healthy] ** 2))
    assert metrics["summary"]["B-md-clean"]["healthy_wheel_leakage_rms"] == pytest.approx(leak)
    assert [t["target"] for t in metrics["targets"]] == [r[0] for r in rep.TARGET_RULES]
    # the other methods are held to the same targets on the same runs, but the MD / GD ratios
    assert list(metrics["targets_other_methods"]) == ["gd"]
    gd_targets = metrics["targets_other_methods"]["gd"]
    assert [t["target"] for t in gd_targets] == [
        r[0] for r in rep.TARGET_RULES if r[0] not in rep.RATIO_TARGETS
    ]
    # recomputed from GD's raw files: healthy wheel 1's largest eta deviation after 5 s
    gd_est = np.load(out / "runs" / "B-gd" / "estimates.npz")
    w1 = next(t for t in gd_targets if t["target"] == "eta_w1_max_deviation_after_5s")
    after = gd_est["t"] >= 5.0
    assert w1["clean"] == pytest.approx(np.abs(gd_est["eta_hat"][after, 0] - 1).max())
    report = (out / "report.md").read_text()
    assert "The same targets for the other methods" in report
    for figure in metrics["figures"]:
        assert (out / figure).is_file() and f"({figure})" in report
    assert "Why GD spreads" in report and "| claim |" in report
    # a threshold is starred exactly when the floor, not margin x fault-free peak, set it
    table = report.split("## Thresholds\n\n", 1)[1].split("\n\n", 1)[0].splitlines()[2:]
    for row, (method, cal) in zip(table, metrics["thresholds"].items()):
        cells = [c.strip() for c in row.strip("|").split("|")][1:-1]
        for cell, name in zip(cells, cal["threshold"]):
            floored = cal["margin"] * cal["fault_free_peak_max"][name] < cal["floor"][name]
            assert cell.endswith("*") == floored, (method, name, cell)
    # the state-error claim also shows the rates' RMSE ratio, from the raw files
    a_md, a_gd = (np.load(out / "runs" / f"A-{m}" / "estimates.npz") for m in ("md", "gd"))
    a_truth = np.load(out / "runs" / "A-md" / "truth.npz")
    after = a_truth["t"] >= 5.0
    rates = [np.sqrt(np.mean((e["x_hat"] - a_truth["x"])[after, 3:] ** 2)) for e in (a_md, a_gd)]
    claim = next(c for c in metrics["claims"] if c["scenario"] == "A" and c["condition"] == "clean"
                 and c["claim"].startswith("similar"))  # fmt: skip
    assert claim["values"]["rate_ratio"] == pytest.approx(rates[0] / rates[1])
    # the body-torque and null-direction parts of the actuator error add up to the error per
    # wheel: the pyramid's A A^T = 4/3 I, so |A e|^2 = 4/3 (|e|^2 - (n.e)^2) at each sample
    for m, e in (("md", a_md), ("gd", a_gd)):
        s = metrics["summary"][f"A-{m}-clean"]
        wheel_ms = np.mean(np.sum((e["fa_hat"] - a_truth["fa"])[after] ** 2, axis=1))
        null_ms = s["null_direction_error_rms"] ** 2
        assert s["body_torque_error_rms"] ** 2 == pytest.approx(4 / 3 * (wheel_ms - null_ms))
        assert s["null_direction_error_share"] == pytest.approx(null_ms / wheel_ms)
    body = metrics["summary"]["A-md-clean"]["body_torque_error_rms"]
    assert claim["values"]["body_torque_ratio"] == pytest.approx(
        body / metrics["summary"]["A-gd-clean"]["body_torque_error_rms"]
    )
    # where MD's actuator-fault error concentrates on B: every 1 s window, by brute force
    e2 = {}
    for m in ("md", "gd"):
        runs = [np.load(out / "runs" / f"B-{m}" / f) for f in ("estimates.npz", "truth.npz")]
        e2[m] = np.sum((runs[0]["fa_hat"] - runs[1]["fa"]) ** 2, axis=1)
    n = round(rep.WORST_INTERVAL_S / 0.01)  # samples recorded every 0.01 s
    sums = [e2["md"][k : k + n].sum() for k in range(e2["md"].size)]
    v = metrics["target_values_per_run"]["B-md"]
    b_est = np.load(out / "runs" / "B-md" / "estimates.npz")
    b_u = np.load(out / "runs" / "B-md" / "truth.npz")["u"]
    np.testing.assert_allclose(
        b_est["excitation"], excitation(b_est["t"], b_u, **rep.EXCITATION_SETTINGS)
    )
    # the saved eta_hat is the decisions' (gated where the torque RMS is below 2 mN m)
    np.testing.assert_array_equal(
        b_est["eta_hat"], effectiveness(b_est["t"], b_u, b_est["fa_hat"], **rep.ETA_SETTINGS)
    )
    # wheel 4's torque, averaged over eta_smooth_s as the ratio does, over the eta window
    # that ends where its eta_hat is worst; and its median over the target's samples
    u4 = np.load(out / "runs" / "B-md" / "truth.npz")["u"][:, 3]
    smooth, window = (round(rep.DECISIONS[k] / 0.01) for k in ("eta_smooth_s", "eta_window_s"))
    mean = np.array([u4[max(j + 1 - smooth, 0) : j + 1].mean() for j in range(u4.size)])
    rms = np.array(
        [np.sqrt(np.mean(mean[max(j + 1 - window, 0) : j + 1] ** 2)) for j in range(u4.size)]
    )
    k = round(v["eta_w4_max_deviation_after_5s_at_s"] / 0.01)
    assert v["eta_w4_max_deviation_after_5s_torque_rms"] == pytest.approx(rms[k])
    median = np.median(rms[round(rep.SETTLE_S / 0.01) :])
    assert v["eta_w4_max_deviation_after_5s_torque_rms_median"] == pytest.approx(median)
    # how long each eta target's estimate was out of its band, from the raw files
    after = b_est["t"] >= rep.SETTLE_S
    for i in rep.HEALTHY_WHEELS:
        key = f"eta_w{i + 1}_max_deviation_after_5s"
        outside = np.abs(b_est["eta_hat"][after, i] - 1.0) > rep.ETA_BAND
        assert v[key + "_outside_band_s"] == pytest.approx(0.01 * outside.sum())
        assert v[key + "_span_s"] == pytest.approx(0.01 * after.sum())
    # and GD's on the same run, which the note quotes beside MD's: GD's healthy wheel 1
    # leaves the band after wheel 3's loss (0.6 s of this run's 7 s), so the value is not 0
    gd_eta = np.load(out / "runs" / "B-gd" / "estimates.npz")["eta_hat"]
    gd_outside = 0.01 * np.sum(np.abs(gd_eta[after, 0] - 1.0) > rep.ETA_BAND)
    gd_clean = metrics["target_values_other_methods_B_clean"]["gd"]
    assert gd_clean["eta_w1_max_deviation_after_5s_outside_band_s"] == pytest.approx(gd_outside)
    assert gd_outside > 0.1
    k = int(np.argmax(sums))
    assert v["actuator_error_worst_interval_from_s"] == pytest.approx(0.01 * k)
    assert v["actuator_error_share_md"] == pytest.approx(sums[k] / e2["md"].sum())
    assert v["actuator_error_share_gd"] == pytest.approx(e2["gd"][k : k + n].sum() / e2["gd"].sum())
    outside = [np.delete(e2[m], np.s_[k : k + n]).sum() for m in ("md", "gd")]
    assert v["actuator_rmse_md_over_gd_outside_it"] == pytest.approx(
        np.sqrt(outside[0] / outside[1])
    )
    # with the features shared by all wheels GD's gradient has no component along the
    # wheels' null direction, so n^T fa_hat stays at its start, 0, to rounding (measured
    # 3e-16 N m over 60 s); each wheel on its own torque lets it move
    shared = metrics["shared_features_B_clean"]
    truth_null = metrics["summary"]["B-md-clean"]["true_null_direction_rms"]
    assert truth_null > 1e-4  # wheel 3's loss from 10 s (6e-4 N m over this 12 s run)
    assert shared["gd"]["null_direction_rms"] < 1e-12 * truth_null
    assert metrics["summary"]["B-gd-clean"]["null_direction_rms"] > 1e-3 * truth_null
    assert shared["md"]["null_direction_rms"] > 1e-3 * truth_null
    assert "shared (the paper's)" in report
