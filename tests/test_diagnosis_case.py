"""The generic diagnosis: a model written here, in a test, and never imported by the
package, goes through `mirrorfdi diagnose FILE --case CASE.toml` and finds the fault that
was injected; the fixed features represent a loss exactly; the estimate does not depend on
the units of the input; and a wrong request is refused before any work."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import TWO_TANKS_MODULE as OWN_MODEL
from helpers import cli_said
from mirrorfdi.cli._app import app
from mirrorfdi.diagnosis import CaseError, load_case

runner = CliRunner()

#: 120 s at 10 Hz; the observer at 1 1/s, so alarms arm after 25 s (`decision_settings`)
CASE = """
[case]
name = "two tanks"

[model]
class = "own_tanks:TwoTanks"
path = "."
parameters = {{ b = {b} }}

[controller]
class = "own_tanks:Hold"
path = "."
parameters = {{ gain = {gain}, amplitude = {amplitude} }}
initial_state = [1.0, 2.0]

[simulation]
dt_s = 0.01
horizon_s = 120.0
sample_step_s = 1.0

[telemetry]
outputs = {{ level_1 = "L1", level_2 = "L2" }}
inputs = {{ pump = "pump_cmd" }}
rate_hz = 10.0

[noise]
outputs = [1e-3, 1e-3]

[estimator]
rate_per_s = 1.0

[calibration]
runs = 3
"""


def _case(folder, b=2.0, gain=1.0, amplitude=0.25):
    (folder / "own_tanks.py").write_text(OWN_MODEL)
    path = folder / "case.toml"
    path.write_text(CASE.format(b=b, gain=gain, amplitude=amplitude))
    return path


def _telemetry(case_path, out, *, eta=1.0, bias=0.0, seed=7):
    """A faulty run of the case's own loop, written as the file a logger would: the pump
    at ``eta`` from 50 s on, sensor 2 off by ``bias`` from 60 s on."""
    import jax
    import jax.numpy as jnp

    from mirrorfdi.simulation import Noise, simulate
    from mirrorfdi.systems import FaultScenario, loss_of_effectiveness, step

    case = load_case(case_path)
    faults = FaultScenario.build(
        1,
        2,
        effectiveness={0: loss_of_effectiveness(eta, 50.0)} if eta != 1.0 else None,
        sensor={1: step(bias, 60.0)} if bias else None,
    )
    traj = simulate(
        case.model,
        case.controller,
        faults,
        jnp.asarray(case.initial_state),
        dt=0.01,
        n_steps=12000,
        save_every=10,
        key=jax.random.key(seed),
        noise=Noise(measurement_std=jnp.full(2, 1e-3), process_std=jnp.zeros(2)),
    ).raise_if_diverged()
    a = traj.arrays()
    table = np.column_stack([a["t"], a["y"], a["u_cmd"]])
    np.savetxt(out, table, delimiter=",", header="t,L1,L2,pump_cmd", comments="")
    return a


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("own")


@pytest.mark.parametrize(
    "eta, bias, isolated",
    [(0.5, 0.0, ["pump"]), (1.0, 0.05, ["sensor 2"])],
    ids=["pump loss", "sensor bias"],
)
def test_a_model_of_its_own_is_diagnosed_from_its_case_file(folder, eta, bias, isolated):
    case = _case(folder)
    file = folder / f"faulty-{eta}-{bias}.csv"
    truth = _telemetry(case, file, eta=eta, bias=bias)
    out = folder / f"out-{eta}-{bias}"
    result = runner.invoke(app, ["diagnose", str(file), "--case", str(case), "--out", str(out)])
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((out / "diagnosis.json").read_text())
    assert said["isolated"] == isolated, said["events"]
    (event,) = said["events"]
    onset = 50.0 if eta != 1.0 else 60.0
    # the sensor channels adapt 40 times slower than the actuators (`SENSOR_RATE_RATIO`):
    # at 1 1/s a bias of 5 noise floors takes about 35 s to cross its floor (measured 34)
    assert onset < event["detected_at"] < onset + (20.0 if eta != 1.0 else 60.0)
    if eta != 1.0:  # the median effectiveness over the alarm, within 0.1 of the truth
        assert event["size"] == pytest.approx(eta, abs=0.1)
    else:  # the largest sensor estimate: 1 - exp(-60 s / 160 s) = 31 % of the bias by the
        # end at the sensors' adaptation rate (lambda / 160), measured 33 %
        assert 0.25 * bias < event["size"] < 1.25 * bias
    assert set(said["thresholds"]) == {"pump", "sensor 1", "sensor 2"}
    assert said["calibration"]["n_runs"] == 3
    with np.load(out / "estimates.npz") as est:
        assert est["eta_hat"].shape == (len(truth["t"]), 1)
    for name in ("report.md", "estimates.png", "events.png"):
        assert (out / name).stat().st_size > 0
    assert "## Thresholds" in (out / "report.md").read_text()


def test_the_file_itself_or_a_recording_can_calibrate_its_thresholds(folder):
    case = _case(folder)
    file = folder / "faulty-self.csv"
    _telemetry(case, file, eta=0.5, seed=3)
    out = folder / "out-self"
    args = ["diagnose", str(file), "--case", str(case), "--out", str(out)]
    result = runner.invoke(app, [*args, "--calibration-segment", "45"])
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((out / "diagnosis.json").read_text())
    assert said["threshold_source"] == "the file's first 45 s, declared fault-free"
    assert said["calibration"]["n_runs"] == 1 and said["isolated"] == ["pump"]
    # or a fault-free recording of the same plant
    healthy = folder / "healthy.csv"
    _telemetry(case, healthy, seed=11)
    result = runner.invoke(app, [*args, "--calibration-file", str(healthy)])
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((out / "diagnosis.json").read_text())
    assert said["threshold_source"] == "1 fault-free recorded file"
    assert said["calibration"]["n_runs"] == 1 and said["isolated"] == ["pump"]


def test_the_estimate_does_not_depend_on_the_inputs_units(folder, tmp_path):
    """The same tanks with the pump in units ten times smaller (b / 10, u x 10): the
    features carry the input's scale, so eta_hat is the same to rounding."""
    from mirrorfdi.diagnosis import (
        build_estimator,
        decision_settings,
        estimator_settings,
        nominal_run,
        read_case_telemetry,
    )

    runs = {}
    for b, gain, amplitude in ((2.0, 1.0, 0.25), (0.2, 10.0, 2.5)):
        sub = tmp_path / f"b{b}"
        sub.mkdir()
        case = load_case(_case(sub, b, gain, amplitude))
        _telemetry(sub / "case.toml", sub / "f.csv", eta=0.6)
        s = estimator_settings(case)
        est = build_estimator(case, s, decision_settings(case, s.rate), nominal_run(case), 0.1)
        tel = read_case_telemetry(case, sub / "f.csv")
        runs[b] = est.observe(tel.t, tel.y, tel.u)
    # the LMI solver's own tolerance (1e-8 relative) bounds how equal the two designs are
    np.testing.assert_allclose(runs[0.2]["eta_hat"], runs[2.0]["eta_hat"], atol=1e-5)
    np.testing.assert_allclose(runs[0.2]["fs_hat"], runs[2.0]["fs_hat"], atol=1e-7)


def test_the_fixed_features_hold_a_loss_and_a_bias_exactly():
    import jax.numpy as jnp

    from mirrorfdi.observers import ChannelConstants, ChannelInputAndBias, channel_mask

    phi = ChannelInputAndBias((2, 0), jnp.array([0.5, 4.0]))
    u = jnp.array([3.0, -1.0, 7.0])
    np.testing.assert_array_equal(phi(jnp.zeros(1), u), [7.0, 0.5, 3.0, 4.0])
    mask = np.asarray(channel_mask(2, 2))
    np.testing.assert_array_equal(mask, [[1, 0], [1, 0], [0, 1], [0, 1]])
    # channel 0 (input 2) at eta = 0.7 with a bias 0.1: w = (eta - 1, b / s)
    w = np.array([[-0.3, 0.0], [0.1 / 0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    fa = w.T @ np.asarray(phi(jnp.zeros(1), u))
    assert fa[0] == pytest.approx((0.7 - 1.0) * 7.0 + 0.1, abs=1e-15)
    np.testing.assert_array_equal(ChannelConstants([1e-3, 2.0])(jnp.zeros(1), u), [1e-3, 2.0])


def test_a_wrong_request_is_refused_before_any_work(folder):
    case = _case(folder)
    file = folder / "bad.csv"
    np.savetxt(file, np.zeros((5, 3)), delimiter=",", header="t,L1,L2", comments="")
    base = ["diagnose", str(file), "--case", str(case), "--out", str(folder / "o")]
    result = runner.invoke(app, [*base, "--noise", "0.1"])
    assert result.exit_code != 0 and "--noise: options of the spacecraft's model" in cli_said(
        result
    )
    result = runner.invoke(app, base)
    assert result.exit_code != 0 and "lacks the columns ['pump_cmd']" in cli_said(result)
    (folder / "no-rate.toml").write_text(case.read_text().replace("rate_per_s = 1.0", ""))
    with pytest.raises(CaseError, match=r"\[estimator\] has no 'rate_per_s'"):
        from mirrorfdi.diagnosis import estimator_settings

        estimator_settings(load_case(folder / "no-rate.toml"))
    (folder / "typo.toml").write_text(case.read_text().replace("runs = 3", "run = 3"))
    with pytest.raises(CaseError, match=r"\[calibration\] has unknown keys \['run'\]"):
        from mirrorfdi.diagnosis import calibration_settings

        calibration_settings(load_case(folder / "typo.toml"))


def test_observe_runs_a_cases_estimator_on_a_file(folder):
    case = _case(folder)
    file = folder / "observed.csv"
    truth = _telemetry(case, file, eta=0.5, seed=5)
    out = folder / "observed"
    args = ["observe", "--case", str(case), "--telemetry", str(file), "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, cli_said(result)
    with np.load(out / "estimates.npz") as est:
        late = truth["t"] > 100.0  # 50 s after the loss: 12 adaptation time constants
        assert np.median(est["eta_hat"][late, 0]) == pytest.approx(0.5, abs=0.05)
    assert json.loads((out / "observe.json").read_text())["method"] == "md"
    result = runner.invoke(app, ["observe", "--case", str(case), "--out", str(out)])
    assert result.exit_code != 0 and "--telemetry FILE" in cli_said(result)


def test_the_spacecrafts_options_are_refused_for_another_case(tmp_path):
    out = str(tmp_path / "o")
    result = runner.invoke(app, ["reproduce", "threetank", "--out", out, "--seeds", "2"])
    assert result.exit_code != 0 and "--seeds: options of the spacecraft's model" in cli_said(
        result
    )
    result = runner.invoke(app, ["reproduce", "--out", out, "--draws", "2"])
    assert result.exit_code != 0 and "--draws: an option of the three-tank" in cli_said(result)
    result = runner.invoke(app, ["train", "--out", out])
    assert result.exit_code != 0 and "or give --case" in cli_said(result)


def test_a_diagnosis_is_scored_against_its_truth_by_hand():
    """Two channels, one fault window each: the pump detected 2 s late with an effectiveness
    of 0.55 against 0.5, a false alarm on sensor 2, sensor 1 missed."""
    from mirrorfdi.diagnosis import alarms_from_events, score
    from mirrorfdi.metrics import detection_metrics

    class Model:
        actuator_fault_names = ("pump",)
        sensor_fault_names = ("sensor 1", "sensor 2")
        n_actuator_faults = 1
        n_sensor_faults = 2

    t = np.arange(0.0, 100.0, 0.5)
    eta = np.where(t >= 40.0, 0.5, 1.0)[:, None]
    fs = np.zeros((t.size, 2))
    fs[(t >= 60) & (t <= 80), 0] = 0.1
    events = [
        {"channel": "pump", "kind": "actuator", "detected_at": 42.0, "cleared_at": None,
         "size": 0.55},
        {"channel": "sensor 2", "kind": "sensor", "detected_at": 10.0, "cleared_at": 12.0,
         "size": 0.02},
    ]  # fmt: skip
    names = ("pump", "sensor 1", "sensor 2")
    alarm = alarms_from_events(t, events, names)
    assert alarm[:, 0].sum() == np.sum(t >= 42.0) and alarm[:, 2].sum() == 4  # [10, 12)
    active = np.concatenate([eta != 1.0, fs != 0.0], axis=1)
    from mirrorfdi.decisions import Event

    metrics = detection_metrics(
        t, alarm=alarm, active=active, channels=names, events=[Event(**e) for e in events]
    )
    result = {"metrics": metrics, "events": events, "isolated": ["pump", "sensor 2"]}
    got = score(result, {"t": t, "eta": eta, "fs": fs}, Model())
    assert (got["windows"], got["detected"], got["missed"]) == (2, 1, 1)
    assert got["max_delay_s"] == 2.0 and got["false_alarms"] == 1
    assert got["wrongly_isolated"] == ["sensor 2"] and got["not_isolated"] == ["sensor 1"]
    assert got["size_error"] == {"pump": pytest.approx(0.05, abs=1e-12)}


def test_a_calibration_segment_shorter_than_the_arming_is_refused(folder):
    case = _case(folder)
    file = folder / "short-segment.csv"
    _telemetry(case, file, eta=0.5, seed=13)
    args = ["diagnose", str(file), "--case", str(case), "--out", str(folder / "seg")]
    result = runner.invoke(app, [*args, "--calibration-segment", "20"])
    # armed after 25 s at 1 1/s, a dwell of 1.25 s
    assert result.exit_code != 0 and "ends before the alarms are armed (25 s)" in cli_said(result)


def _estimator(case_path, method="md"):
    from mirrorfdi.diagnosis import (
        build_estimator,
        decision_settings,
        estimator_settings,
        nominal_run,
    )

    case = load_case(case_path)
    s = estimator_settings(case, method)
    return build_estimator(case, s, decision_settings(case, s.rate), nominal_run(case), 0.1)


@pytest.mark.parametrize("method", ["md", "ekf"])
def test_a_hypothesis_frees_only_its_channels_and_all_of_them_is_the_estimator(folder, method):
    """The hypotheses run as one vectorised program: the one with every channel free and
    the sensors at their own rate is the estimator `observe` runs (to rounding), and a
    channel outside a hypothesis keeps its estimate at zero (the filters': frozen)."""
    from mirrorfdi.diagnosis import read_case_telemetry
    from mirrorfdi.diagnosis._hypotheses import fault_hypotheses, observe_hypotheses

    case = _case(folder)
    file = folder / "faulty-hyp.csv"
    _telemetry(case, file, eta=0.6, bias=0.02, seed=5)
    est = _estimator(case, method)
    tel = read_case_telemetry(load_case(case), file)
    hyps = fault_hypotheses(3, 3)
    runs = observe_hypotheses(est, tel.t, tel.y, tel.u, hyps)
    alone = est.observe(tel.t, tel.y, tel.u)
    every = hyps.index((0, 1, 2))
    for key in ("fa_hat", "fs_hat", "r", "eta_hat"):
        np.testing.assert_allclose(runs[key][every], alone[key], rtol=1e-9, atol=1e-12)
    exact = 0.0 if method == "md" else 1e-4  # a frozen filter state moves by 1e-6 of its walk
    for i, h in enumerate(hyps):
        assert np.abs(runs["fa_hat"][i]).max() <= exact or 0 in h
        for j in (1, 2):
            assert np.abs(runs["fs_hat"][i][:, j - 1]).max() <= exact * 1e-2 or j in h


@pytest.mark.parametrize(
    "eta, bias, isolated",
    [(0.5, 0.0, ["pump"]), (1.0, 0.05, ["sensor 2"])],
    ids=["pump loss", "sensor bias"],
)
def test_hypotheses_isolate_the_one_fault_of_a_model_of_its_own(tmp_path, eta, bias, isolated):
    """The set-point's wave at a fifth of the other tests' (what the observer's held
    measurement lags behind between samples leaves a fault-free residual of 3 noise stds at
    the full wave, 1.2 at a fifth); the pump's weights then converge slowly, and its loss is
    a fit by the share of the no-fault residual it leaves (8e-5, measured)."""
    case = _case(tmp_path, amplitude=0.05)
    file = tmp_path / "faulty.csv"
    _telemetry(case, file, eta=eta, bias=bias)
    out = tmp_path / "out"
    args = ["diagnose", str(file), "--case", str(case), "--out", str(out)]
    result = runner.invoke(app, [*args, "--isolation", "hypotheses"])
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((out / "diagnosis.json").read_text())
    assert said["isolated"] == isolated, said["events"]
    iso = said["isolation"]
    assert iso["mode"] == "hypotheses" and iso["hypotheses"] == 7
    assert iso["fit_threshold"] >= 2.0  # never below the number of outputs
    assert iso["samples_diagnosed_as"]["none fits"] < 300  # of 1201: the onset's windows
    with np.load(out / "estimates.npz") as est:
        assert est["hypothesis_fit"].shape == (7, 1201)
    assert (out / "hypotheses.png").stat().st_size > 0
    if eta != 1.0:
        assert all(abs(e["size"] - eta) < 0.1 for e in said["events"])


@pytest.mark.early
def test_a_model_of_its_own_learns_its_features_and_diagnoses_with_them(tmp_path):
    """`train --case` on the two tanks (24, 8 and 8 runs of 60 s, 400 steps: `--quick`'s
    counts), then `diagnose --case --trained`: the learned features find the pump's
    loss, and only it (with 8 training runs and 200 steps sensor 2 was raised too, at
    117 s)."""
    case = _case(tmp_path)
    case.write_text(
        case.read_text()
        + "\n[training]\nruns = 24\nvalidation_runs = 8\ntest_runs = 8\nmax_steps = 400\n"
        + "horizon_s = 60.0\n"
    )
    trained = tmp_path / "trained"
    result = runner.invoke(app, ["train", "--case", str(case), "--out", str(trained)])
    assert result.exit_code == 0, cli_said(result)
    meta = json.loads((trained / "metadata.json").read_text())
    assert meta["case"] == "two tanks" and meta["dataset"]["n_train"] == 24
    # the spacecraft's times in units of its 0.2 s time constant, here 1 s: windows of 25 s
    assert meta["dataset"]["distribution"]["min_duration"] == pytest.approx(25.0)
    assert meta["training"]["fa"]["passthrough"] == [2]  # the pump's input, after x (2)
    file = tmp_path / "faulty.csv"
    _telemetry(case, file, eta=0.5)
    out = tmp_path / "out"
    args = ["diagnose", str(file), "--case", str(case), "--out", str(out)]
    result = runner.invoke(app, [*args, "--trained", str(trained)])
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((out / "diagnosis.json").read_text())
    assert said["estimator"]["built"]["features"].startswith("learned")
    assert said["isolated"] == ["pump"], said["events"]
    assert all(abs(e["size"] - 0.5) < 0.1 for e in said["events"])
    result = runner.invoke(app, [*args, "--trained", str(trained), "--method", "ekf"])
    assert result.exit_code != 0 and "adaptive observers (md, gd)" in cli_said(result)
    seen = tmp_path / "observed"
    observe = ["observe", "--case", str(case), "--telemetry", str(file), "--out", str(seen)]
    result = runner.invoke(app, [*observe, "--trained", str(trained)])
    assert result.exit_code == 0, cli_said(result)
    built = json.loads((seen / "observe.json").read_text())["estimator"]
    assert built["features"].startswith("learned")


def test_a_calibration_run_is_simulated_once_per_case_and_process(tmp_path):
    from mirrorfdi.diagnosis import simulated_record

    path = _case(tmp_path)
    case = load_case(path)
    first = simulated_record(case, 101, 10, 3, 0.0)
    assert simulated_record(case, 101, 10, 3, 0.0) is first  # the same arrays, not a rerun
    again = simulated_record(load_case(path), 101, 10, 3, 0.0)  # a case loaded anew
    assert again is not first
    for a, b in zip(first, again):  # deterministic in its seed
        np.testing.assert_array_equal(a, b)
    other = simulated_record(case, 101, 10, 4, 0.0)
    assert not np.array_equal(other[1], first[1])
