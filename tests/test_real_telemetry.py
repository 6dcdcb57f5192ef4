"""Telemetry like a real spacecraft's: wheel speeds in every format, what is read off a file,
and the diagnosis of every file the simulator writes."""

import json
import math

import numpy as np
import pyarrow as pa
import pyarrow.csv
import pyarrow.parquet
import pytest
from typer.testing import CliRunner

from helpers import cli_said
from mirrorfdi import ShapeError
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.casestudies.spacecraft import _telemetry as sct
from mirrorfdi.cli._app import app

runner = CliRunner()
RPM = 2 * math.pi / 60


@pytest.fixture(scope="module")
def spinning(tmp_path_factory):
    """3 s of the plant with wheel momentum (wheels spinning, 100 Hz control), as CSV,
    Parquet and two npz files at 100 Hz: one with a wheel_speed array, one (the simulator's
    trajectory.npz of such a plant) with the wheel states in x only."""
    folder = tmp_path_factory.mktemp("spinning")
    plant = sc.Spacecraft(wheel_momentum=True)
    run = sc.run_scenario(
        "nominal",
        horizon=3.0,
        noise_std=1e-4,
        control_rate=100.0,
        wheel_speed0=np.array([100.0, -200.0, 300.0, 50.0]) * RPM,
        plant=plant,
    )
    columns, truth = sc.operator_telemetry(plant, run.trajectory, 10)
    table = pa.table(columns)
    pyarrow.csv.write_csv(table, folder / "tel.csv")
    pyarrow.parquet.write_table(table, folder / "tel.parquet")
    speeds = np.stack([columns[f"wheel_speed_{i}"] for i in range(1, 5)], axis=1)
    arrays = {k: v[::10] for k, v in run.trajectory.arrays().items()}
    np.savez(folder / "with.npz", **{k: arrays[k] for k in ("t", "y", "u_cmd")}, wheel_speed=speeds)
    np.savez(folder / "states.npz", **arrays)
    return folder, columns, speeds, truth


def test_wheel_speeds_read_the_same_from_csv_parquet_and_npz(spinning):
    folder, columns, speeds, truth = spinning
    np.testing.assert_array_equal(speeds, truth["x"][:, 6:10])  # the tachometers' states
    assert np.abs(speeds).max() > 250 * RPM
    for name in ("tel.csv", "tel.parquet", "with.npz", "states.npz"):
        tel = sct.read(folder / name, sc.Spacecraft())
        # CSV holds shortest round-trip decimals: equal to the bit
        np.testing.assert_array_equal(tel.signals["wheel_speed"], speeds, err_msg=name)
        np.testing.assert_array_equal(tel.t, columns["t"], err_msg=name)
    # a file without them reads as before, with no signal
    plain = {k: v for k, v in columns.items() if not k.startswith("wheel_speed")}
    pyarrow.csv.write_csv(pa.table(plain), folder / "plain.csv")
    assert sct.read(folder / "plain.csv", sc.Spacecraft()).signals == {}


def test_wheel_speeds_that_do_not_fit_are_refused_by_name(spinning, tmp_path):
    folder, columns, speeds, _ = spinning
    system = sc.Spacecraft()

    def write(name, cols):
        pyarrow.csv.write_csv(pa.table(cols), tmp_path / name)
        return tmp_path / name

    no_three = {k: v for k, v in columns.items() if k != "wheel_speed_3"}
    with pytest.raises(ValueError, match=r"lacks \['wheel_speed_3'\]: the wheel_speed columns "
                       r"come all 4 \(wheel_speed_1 .. wheel_speed_4\) or none"):  # fmt: skip
        sct.read(write("a.csv", no_three), system)
    with pytest.raises(ValueError, match="has the column 'wheel_speed_5', but the model has 4"):
        sct.read(write("b.csv", dict(columns, wheel_speed_5=columns["wheel_speed_1"])), system)
    n = len(columns["t"])  # wheels at 3000 rpm, written in rpm
    rpm = dict(columns, **{f"wheel_speed_{i}": np.full(n, 3000.0) for i in range(1, 5)})
    with pytest.raises(ValueError, match=r"beyond 1047 rad/s \(10 000 rpm\); the wheel speeds "
                       r"must be in rad/s \(rpm\?\)"):  # fmt: skip
        sct.read(write("c.csv", rpm), system)
    arrays = dict(np.load(folder / "with.npz"))
    np.savez(tmp_path / "d.npz", **dict(arrays, wheel_speed=speeds[:, :3]))
    with pytest.raises(ShapeError, match=r"wheel_speed must have shape \(N, 4\) with N = 301 "
                       r"samples of t, got \(301, 3\)"):  # fmt: skip
        sct.read(tmp_path / "d.npz", system)
    gap = dict(columns, wheel_speed_2=columns["wheel_speed_2"].copy())
    gap["wheel_speed_2"][100:110] = np.nan  # a missing reading is a missing sample, held
    tel = sct.read(write("e.csv", gap), system)
    assert tel.missing.sum() == 10 and tel.missing[100:110].all()
    inf = dict(columns, wheel_speed_4=columns["wheel_speed_4"].copy())
    inf["wheel_speed_4"][50] = np.inf
    with pytest.raises(ValueError, match=r"wheel_speed holds inf \(wheel_speed_4 at t = 0.5 s\); "
                       "a missing sample is an empty cell or NaN, not infinity"):  # fmt: skip
        sct.read(write("f.csv", inf), system)
    with pytest.raises(ValueError, match="yaw_rate holds no value at all"):
        sct.read(write("g.csv", dict(columns, yaw_rate=np.full(len(columns["t"]), np.nan))), system)
    # spaces around a header's names are an export's: read as the names
    pyarrow.csv.write_csv(pa.table(columns), tmp_path / "h.csv")
    text = (tmp_path / "h.csv").read_text()
    (tmp_path / "h.csv").write_text(text.replace('"roll"', '" roll"', 1))
    np.testing.assert_array_equal(sct.read(tmp_path / "h.csv", system).y[:, 0], columns["roll"])
    (tmp_path / "i.csv").write_text(text.replace(",", ";"))
    with pytest.raises(ValueError, match="are they separated by commas"):
        sct.read(tmp_path / "i.csv", system)


def test_noise_level_and_control_period_are_read_off_the_samples():
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 60.0, 0.01)
    smooth = np.stack([0.2 * np.sin(0.2 * t + k) for k in range(6)], axis=1)
    y = smooth + np.concatenate(
        [3e-4 * rng.standard_normal((len(t), 3)), 1e-5 * rng.standard_normal((len(t), 3))], 1
    )
    y[1000] += 0.05  # a spike and a step do not count
    y[3000:] += 0.01
    attitude, rate = sct.noise_level(y)
    # the median absolute deviation of 6000 normal samples is within 3 % of its law's
    assert attitude == pytest.approx(3e-4, rel=0.03) and rate == pytest.approx(1e-5, rel=0.03)
    # without noise the signal's own second difference is left: at most 0.2 (0.2 rad/s)^2
    # (0.01 s)^2 = 8e-7, over 0.6745 sqrt 6
    assert max(sct.noise_level(smooth)) < 8e-7 / (0.6745 * math.sqrt(6))
    u = np.repeat(rng.standard_normal((600, 4)), 10, axis=0)  # a 10x slower loop, held
    assert sct.control_period(u) == (10, 1.0)
    assert sct.control_period(rng.standard_normal((500, 4))) == (1, 1.0)
    assert sct.control_period(np.zeros((500, 4))) == (1, 0.0)


def _simulate(folder, *options):
    result = runner.invoke(
        app, ["simulate", "spacecraft", "--scenario", "A", "--horizon", "14", "--out", str(folder),
              "--noise", "1e-4", *options],
    )  # fmt: skip
    assert result.exit_code == 0, cli_said(result)


def _diagnose(file, out, *options):
    result = runner.invoke(
        app, ["diagnose", str(file), "--out", str(out), "--calibration-runs", "2", *options]
    )
    assert result.exit_code == 0, cli_said(result)
    return json.loads((out / "diagnosis.json").read_text())


@pytest.mark.early
def test_every_file_the_simulator_writes_is_diagnosed(tmp_path):
    """Scenario A over 14 s: wheel 3 at half effectiveness from 10 s, nothing else."""
    _simulate(
        tmp_path / "sim",
        "--wheel-momentum",
        "--wheel-speed0", "200", "-150", "100", "250",
        "--control-rate", "100",
        "--attitude-offset", "0.01", "-0.008", "0.006",
        "--attitude-noise", "1e-4",
        "--rate-noise", "2e-4",
        "--telemetry-rate", "100",
    )  # fmt: skip
    sim = tmp_path / "sim"
    assert {"trajectory.npz", "telemetry.csv", "truth.npz"} <= {p.name for p in sim.iterdir()}
    info = json.loads((sim / "trajectory.json").read_text())
    assert info["control_rate_hz"] == 100 and info["wheel_speed0_rpm"] == [200, -150, 100, 250]
    header = (sim / "telemetry.csv").read_text().splitlines()[0]
    assert header.endswith('"wheel_speed_1","wheel_speed_2","wheel_speed_3","wheel_speed_4"')
    for name, options in (
        ("telemetry.csv", ["--truth", str(sim / "truth.npz")]),
        ("trajectory.npz", []),
    ):
        d = _diagnose(sim / name, tmp_path / name, *options)
        assert d["model"]["wheel_speeds"], name
        assert d["model"]["wheel_decisions"] == "wheel speeds", name
        assert d["model"]["control_rate_hz"] == pytest.approx(100.0), name
        # the rate noise was twice the attitude's, and is read as such (+- 20 %)
        noise = d["model"]["noise_estimated"]
        assert noise["rate_rad_s"] / noise["attitude_rad"] == pytest.approx(2.0, rel=0.2), name
        assert d["isolated"] == ["wheel 3"], (name, d["events"])
        assert 10.0 < d["first_alarm_s"] < 13.0, name
        assert d["metrics"]["detection"]["false_alarms"] == 0, name
    # wheel speeds in other units (or wheels of another inertia) break the wheels' torque
    # balance: the wheel decisions fall back on the estimator, and the report says why
    table = pyarrow.csv.read_csv(sim / "telemetry.csv")
    doubled = {c: table.column(c).to_numpy() for c in table.column_names}
    doubled |= {c: 2 * v for c, v in doubled.items() if c.startswith("wheel_speed")}
    pyarrow.csv.write_csv(pa.table(doubled), tmp_path / "doubled.csv")
    d = _diagnose(tmp_path / "doubled.csv", tmp_path / "doubled", "--truth", str(sim / "truth.npz"))
    assert d["model"]["wheel_decisions"] == "observer"
    assert d["model"]["wheel_torque_balance"] == pytest.approx(2.0, rel=0.02)
    assert (
        "The wheels' torque balance does not hold"
        in (tmp_path / "doubled" / "report.md").read_text()
    )
    result = runner.invoke(app, ["simulate", "spacecraft", "--out", str(tmp_path / "y"),
                                 "--wheel-speed-noise", "0.01"])  # fmt: skip
    assert result.exit_code != 0 and "needs --wheel-momentum and --telemetry-rate" in cli_said(
        result
    )
    # a truth.npz is not telemetry, and the error says what to do
    result = runner.invoke(app, ["diagnose", str(sim / "truth.npz"), "--out", str(tmp_path / "x")])
    assert result.exit_code != 0 and "diagnose the telemetry.csv beside it" in cli_said(result)
    assert not (tmp_path / "x").exists()


def test_the_model_without_wheel_momentum_is_diagnosed_and_the_report_says_what_it_lacks(
    tmp_path,
):
    _simulate(tmp_path / "plain")
    d = _diagnose(tmp_path / "plain" / "trajectory.npz", tmp_path / "d")
    assert not d["model"]["wheel_speeds"]
    assert d["isolated"] == ["wheel 3"], d["events"]
    report = (tmp_path / "d" / "report.md").read_text()
    assert "**The file has no wheel speeds**" in report
    assert "The thresholds were calibrated on 2 fault-free runs of 14 s" in report


def test_the_tachometers_give_the_torque_each_wheel_delivered():
    """Scenario A at 100 Hz control, recorded at 100 Hz without noise: over each interval a
    wheel's speed and the body's rates give the torque it delivered (eta times the held
    command) to rounding, whatever the body's inertia, which the torque balance never uses."""
    rng = np.random.default_rng(2)
    axes = np.asarray(sc.wheel_axes()) + 0.01 * rng.standard_normal((3, 4))
    axes /= np.linalg.norm(axes, axis=0)
    plant = sc.Spacecraft(
        wheel_momentum=True, inertia=np.diag([1.04, 0.97, 0.83]), axes=axes,
        wheels_in_inertia=False,
    )  # fmt: skip
    run = sc.run_scenario(
        "A", horizon=16.0, control_rate=100.0, plant=plant, save_every=10,
        wheel_speed0=np.array([300.0, -100.0, 200.0, -250.0]) * RPM,
    )  # fmt: skip
    tr = run.trajectory
    t, y, speeds = np.asarray(tr.t), np.asarray(tr.y), np.asarray(tr.x)[:, 6:10]
    wrong_body = sc.Spacecraft(measured_wheel_speeds=True, axes=axes)  # nominal inertia
    torque = sct.delivered_torque(wrong_body, t, y, speeds)
    applied = np.asarray(tr.u_applied)
    # differences of speeds of ~30 rad/s: rounding ~1e-14 rad/s, times J_w / 0.01 s
    np.testing.assert_allclose(torque[:-1], applied[:-1], rtol=0, atol=1e-12)
    assert np.abs(applied[t > 10.5, 2] - 0.5 * np.asarray(tr.u_cmd)[t > 10.5, 2]).max() < 1e-15

    eta, _ = sct.wheel_speed_effectiveness(wrong_body, t, y, np.asarray(tr.u_cmd), speeds)
    # a whole window (4 s, after the 0.2 s mean) past the onset at 10 s, the ratio is the
    # loss to rounding
    np.testing.assert_allclose(eta[(t > 14.3) & (t < t[-1]), 2], 0.5, atol=1e-9)
    np.testing.assert_allclose(eta[(t > 5) & (t < 10), :], 1.0, atol=1e-9)


def test_the_torque_balance_tells_noisy_tachometers_from_a_loop_faster_than_the_telemetry(
    spinning,
):
    """Without noise on the tachometers and with the loop at the telemetry's rate, what the
    torque balance leaves is the rates' noise; white noise on the speeds enters differenced
    (lag-one correlation -1/2, std J_w sqrt 2 sigma / dt); a loop at 1 kHz under 100 Hz
    telemetry changes the command within each sample, with independent samples."""
    _, columns, speeds, _ = spinning
    model = sc.Spacecraft(measured_wheel_speeds=True)
    t = columns["t"]
    y = np.stack([columns[c] for c in ("roll", "pitch", "yaw", "roll_rate", "pitch_rate",
                                       "yaw_rate")], axis=1)  # fmt: skip
    u = np.stack([columns[f"u_wheel_{i}"] for i in range(1, 5)], axis=1)
    clean = sct.torque_balance_scatter(model, t, y, u, speeds, rate_noise=1e-4)
    # 300 samples: the MAD of the rates' noise is within 20 % of its law's
    assert clean["scatter"] == pytest.approx(clean["predicted"], rel=0.2)
    assert clean["predicted"] == pytest.approx(0.01 * math.sqrt(2) * 1e-4 / 0.01)
    rng = np.random.default_rng(1)
    noisy = sct.torque_balance_scatter(
        model, t, y, u, speeds + 0.01 * rng.standard_normal(speeds.shape), rate_noise=1e-4
    )
    assert noisy["excess"] == pytest.approx(0.01 * math.sqrt(2) * 0.01 / 0.01, rel=0.2)
    assert noisy["lag1"] == pytest.approx(-0.5, abs=0.12)
    fast = sc.run_scenario(
        "nominal", horizon=3.0, noise_std=1e-4, plant=sc.Spacecraft(wheel_momentum=True),
        save_every=10,
    ).trajectory  # fmt: skip
    f = sct.torque_balance_scatter(
        model, np.asarray(fast.t), np.asarray(fast.y), np.asarray(fast.u_cmd),
        np.asarray(fast.x)[:, 6:10], rate_noise=1e-4,
    )  # fmt: skip
    assert f["excess"] > 3 * f["predicted"] and f["lag1"] > -0.25


def test_the_calibration_runs_carry_the_files_tachometer_noise():
    from mirrorfdi.casestudies.spacecraft import _calibration as cal

    plan = cal.CalibrationPlan(
        n_samples=601, every=10, control_every=10, attitude_noise=1e-4, rate_noise=1e-4,
        wheel_speed_max=300 * RPM, runs=1, wheel_speed_noise=0.02,
    )  # fmt: skip
    (t, y, u, noisy), drawn = cal.calibration_run(plan, 0)
    (_, y0, u0, clean), _ = cal.calibration_run(
        cal.dataclasses.replace(plan, wheel_speed_noise=0.0), 0
    )
    np.testing.assert_array_equal(y, y0)  # the same run otherwise
    # 601 x 4 normal samples: the std is within 5 % of its law's
    assert np.std(noisy - clean) == pytest.approx(0.02, rel=0.05)
    assert len(t) == 601 and abs(np.asarray(drawn["inertia_scale"]) - 1).max() == pytest.approx(
        0.05
    )
    assert "(0.02 rad/s on the wheel speeds)" in plan.describe()
