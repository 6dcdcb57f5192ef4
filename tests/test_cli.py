"""The command line, run in-process as a user would call it."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import cli_said
from mirrorfdi import ConfigurationError
from mirrorfdi.casestudies import spacecraft
from mirrorfdi.cli._app import app

runner = CliRunner()


def test_simulate_writes_the_documented_files(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(
        app, ["simulate", "spacecraft", "--scenario", "B", "--out", str(out), "--horizon", "16"]
    )
    assert result.exit_code == 0, result.output
    with np.load(out / "trajectory.npz") as f:
        data = dict(f)
    n = 16001
    shapes = {
        "t": (n,),
        "x": (n, 6),
        "y": (n, 6),
        "u_cmd": (n, 4),
        "u_applied": (n, 4),
        "eta": (n, 4),
        "fa": (n, 4),
        "fs": (n, 3),
    }
    for name, shape in shapes.items():
        assert data[name].shape == shape, name
    t = data["t"]
    assert t[0] == 0.0 and t[-1] == 16.0 and np.allclose(np.diff(t), 1e-3)
    np.testing.assert_allclose(data["fa"], (data["eta"] - 1) * data["u_cmd"], atol=1e-17)
    np.testing.assert_allclose(data["u_applied"], data["eta"] * data["u_cmd"], atol=1e-17)
    # roll sensor fault starts at 15 s in scenario B
    assert np.all(data["fs"][t < 15.0] == 0) and np.abs(data["fs"][t > 15.1, 0]).max() > 0
    assert (out / "trajectory.png").stat().st_size > 10_000
    summary = json.loads((out / "trajectory.json").read_text())
    assert summary["scenario"] == "B" and summary["n_samples"] == n


def test_noise_option_changes_only_the_measurements(tmp_path):
    args = ["simulate", "spacecraft", "--scenario", "nominal", "--horizon", "1"]
    assert runner.invoke(app, [*args, "--out", str(tmp_path / "a")]).exit_code == 0
    assert (
        runner.invoke(app, [*args, "--out", str(tmp_path / "b"), "--noise", "1e-3"]).exit_code == 0
    )
    with (
        np.load(tmp_path / "a" / "trajectory.npz") as fa,
        np.load(tmp_path / "b" / "trajectory.npz") as fb,
    ):
        a, b = dict(fa), dict(fb)
    np.testing.assert_array_equal(a["y"], a["x"])
    assert 5e-4 < np.std(b["y"] - b["x"]) < 2e-3


def test_bad_input_gives_one_clear_line(tmp_path):
    result = runner.invoke(
        app, ["simulate", "spacecraft", "--scenario", "C", "--out", str(tmp_path)]
    )
    assert result.exit_code != 0 and "scenario" in result.output
    # An impossible horizon is reported by the console entry point as an error, not a traceback.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mirrorfdi.cli",
            "simulate",
            "spacecraft",
            "--out",
            str(tmp_path),
            "--horizon",
            "0.0005",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert "error:" in proc.stderr and "whole number of steps" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_options_and_files_are_refused_before_any_work(tmp_path):
    for args, message in (
        (["simulate", "spacecraft", "--horizon", "0"], "must be positive, got 0.0"),
        (["simulate", "spacecraft", "--dt", "-1e-3"], "must be positive, got -0.001"),
        (["simulate", "spacecraft", "--noise", "-1"], "Input should be greater than or equal to 0"),
        (["observe", "spacecraft", "--window", "0"], "must be positive, got 0.0"),
        (["observe", "spacecraft", "--telemetry", str(tmp_path / "none.npz")], "does not exist"),
    ):
        result = runner.invoke(app, [*args, "--out", str(tmp_path / "o")])
        assert result.exit_code != 0
        assert message in cli_said(result), result.output
    # the missing telemetry file is refused before the output folder is made
    assert not (tmp_path / "o").exists()


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("mirrorfdi ")


def test_isolability_writes_json_markdown_and_figures(tmp_path):
    import json as _json

    out = tmp_path / "iso"
    result = runner.invoke(
        app, ["isolability", "spacecraft", "--order", "1", "--outputs", "3", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    data = _json.loads((out / "isolability.json").read_text())
    assert data["order"] == 1 and data["outputs"] == 3 and data["n_samples"] == 601
    # attitude-only outputs at order 1: no actuator signature yet (relative degree 2)
    for k in ("a1", "a2", "a3", "a4"):
        assert data["channels"][k]["defined"] is False
    for k in ("s1", "s2", "s3"):
        assert {"min_deg", "median_deg", "max_deg", "frac_isolable"} <= set(data["channels"][k])
    assert data["ranks"]["C_R"] == {"min": 6, "max": 6}
    assert data["relative_degree"] == {"roll": 2, "pitch": 2, "yaw": 2}
    assert (out / "isolability.md").read_text().startswith("Isolability, order R = 1")
    for png in ("angles.png", "pairwise.png"):
        assert (out / png).stat().st_size > 10_000


def test_windowed_isolability_writes_windowed_json(tmp_path):
    import json as _json

    out = tmp_path / "win"
    result = runner.invoke(
        app,
        [
            "isolability",
            "spacecraft",
            "--window",
            "1",
            "--t0",
            "10",
            "--loop",
            "closed",
            "--noise",
            "1e-4",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    data = _json.loads((out / "windowed.json").read_text())
    assert set(data["parameters"]) == {"eta1", "eta2", "eta3", "eta4", "b_roll", "b_pitch", "b_yaw"}
    for p in data["parameters"].values():
        assert {"angle_deg", "crlb_std", "crlb_std_single"} <= set(p)
    assert data["rank"] == 7 and data["n_samples"] == 101 and data["condition_number"] > 1


def test_observe_writes_estimates_and_metrics_and_replays_telemetry(tmp_path, monkeypatch):
    # the effectiveness settings come from the case study when not given
    monkeypatch.setitem(spacecraft.ETA_SETTINGS, "window", 3.0)
    horizon = ["--horizon", "12"]
    out = tmp_path / "obs"
    result = runner.invoke(
        app,
        [
            "observe",
            "spacecraft",
            "--scenario",
            "A",
            "--law",
            "md",
            "--features",
            "fixed",
            "--out",
            str(out),
            *horizon,
        ],
    )
    assert result.exit_code == 0, result.output
    with np.load(out / "estimates.npz") as f:
        est = dict(f)
    n = 12001
    for name, shape in {
        "t": (n,),
        "x_hat": (n, 6),
        "fa_hat": (n, 4),
        "fs_hat": (n, 3),
        "eta_hat": (n, 4),
        "excitation": (n, 4),
        "r": (n, 6),
    }.items():
        assert est[name].shape == shape, name
    summary = json.loads((out / "metrics.json").read_text())
    # without --window / --smooth, the effectiveness settings the reproduction decides on
    assert (
        summary["eta_window_s"],
        summary["eta_smooth_s"],
        summary["eta_min_excitation"],
    ) == (3.0, spacecraft.ETA_SETTINGS["smooth"], spacecraft.ETA_SETTINGS["min_excitation"])
    wheel3 = summary["metrics"]["actuators"]["wheel 3"]
    assert wheel3["fault_time_s"] == pytest.approx(2.001)  # wheel 3 faulty from 10 s
    assert summary["metrics"]["actuators"]["wheel 2"]["rmse_fault"] is None  # from 20 s
    assert set(summary["metrics"]["states"]) == {
        "roll",
        "pitch",
        "yaw",
        "roll rate",
        "pitch rate",
        "yaw rate",
    }
    assert summary["lyapunov"]["V0"] > 0
    for figure in ("estimates.png", "lyapunov.png"):
        assert (out / figure).stat().st_size > 10_000
    # the same run recorded by `simulate` and observed offline gives the same estimates
    sim = tmp_path / "sim"
    assert (
        runner.invoke(
            app, ["simulate", "spacecraft", "--scenario", "A", "--out", str(sim), *horizon]
        ).exit_code
        == 0
    )
    off = tmp_path / "off"
    result = runner.invoke(
        app,
        [
            "observe",
            "spacecraft",
            "--features",
            "fixed",
            "--telemetry",
            str(sim / "trajectory.npz"),
            "--out",
            str(off),
            # the count that follows the stiffness: at 1 kHz h * 800 1/s < 1, so it keeps the
            # observer's 2 steps per sample
            "--step-share",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    with np.load(off / "estimates.npz") as f:
        replay = dict(f)
    # Not bit for bit: `simulate` compiles the plant without the observer, and XLA's fusion
    # changes the last bits of y; the stiff onset of the MD law amplifies those 1e-16 over
    # 12 s (measured: 7e-11 with the normalised law; 1.4e-9 N m in fa_hat with the raw law,
    # 1e-6 of the wheel-3 fault estimate there), still far below any physical scale.
    for name in ("x_hat", "fa_hat", "fs_hat"):
        np.testing.assert_allclose(replay[name], est[name], rtol=0, atol=1e-8)
    # eta_hat divides by the window's input energy, tiny in the first samples
    np.testing.assert_allclose(replay["eta_hat"], est["eta_hat"], rtol=0, atol=1e-6)
    offline = json.loads((off / "metrics.json").read_text())
    assert offline["mode"] == "telemetry" and offline["input"] == "u_cmd"
    assert offline["step_share"] == 1.0 and summary["step_share"] is None


def test_observe_rejects_bad_telemetry_in_one_line(tmp_path):
    t = np.arange(0, 1, 1e-2)
    t[7] += 3e-3
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=t, y=np.zeros((t.size, 6)), u_cmd=np.zeros((t.size, 4)))
    result = runner.invoke(
        app, ["observe", "spacecraft", "--telemetry", str(bad), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code != 0
    assert "fixed sample rate" in str(result.exception) + result.output
    nokeys = tmp_path / "nokeys.npz"
    np.savez(nokeys, t=np.arange(3.0))
    result = runner.invoke(
        app, ["observe", "spacecraft", "--telemetry", str(nokeys), "--out", str(tmp_path / "o")]
    )
    assert "must hold arrays t, y and u_cmd" in str(result.exception) + result.output
    result = runner.invoke(
        app, ["observe", "spacecraft", "--step-share", "0", "--out", str(tmp_path / "o")]
    )
    assert result.exit_code != 0 and "must be positive, got 0.0" in result.output


@pytest.mark.early
def test_bench_runs_the_checkout_benchmarks_and_refuses_a_folder_without_them(tmp_path):
    out = tmp_path / "bench.json"
    result = runner.invoke(
        app, ["bench", "--quick", "--only", "isolability", "--repeats", "1", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    results = json.loads(out.read_text())
    # the section it ran, with the JAX Jacobians agreeing with SymPy's to rounding
    assert set(results) == {"machine", "matmul_peak_gflops", "isolability"}
    assert results["isolability"]["max_relative_difference"] < 1e-12
    with pytest.raises(ConfigurationError, match="none in .*Run it from a clone"):
        runner.invoke(app, ["bench", "--source", str(tmp_path)], catch_exceptions=False)


def test_the_command_line_keeps_its_compilations_between_processes(tmp_path, monkeypatch):
    """JAX's own variable names the folder when set (the test session sets it); otherwise
    $XDG_CACHE_HOME/mirrorfdi/jax. A fresh process fills it, and a second one finds there
    what it would compile."""
    from mirrorfdi.cli import compilation_cache_dir

    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "given"))
    assert compilation_cache_dir() == tmp_path / "given"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    cache = tmp_path / "xdg" / "mirrorfdi" / "jax"
    assert compilation_cache_dir() == cache
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    command = [sys.executable, "-m", "mirrorfdi.cli", "simulate", "spacecraft", "--horizon"]
    command += ["0.2", "--scenario", "A", "--out", str(tmp_path / "run")]
    subprocess.run(command, check=True, env=env, capture_output=True)
    entries = set(p.name for p in cache.iterdir())
    assert entries  # every program of the run, however small
    subprocess.run(command, check=True, env=env, capture_output=True)
    assert set(p.name for p in cache.iterdir()) == entries  # nothing new to compile
