"""The three-tank benchmark against independent answers: its output map and isolability
derived again in SymPy from the equations (not from the code), SciPy's principal angles, and
the conservation of water through the simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import sympy as sp

from mirrorfdi import geometry as geo
from mirrorfdi.casestudies import threetank as tt
from mirrorfdi.systems import check_model_products, validate_system


def sympy_output_map(order):
    """(C_R, F_a, E_s) of Y_R = (y, y', ..., y^(R)) for the benchmark, written from its
    equations: A h1' = Q1 - q13, A h2' = Q2 + q32 - q20, A h3' = q13 - q32, each q a
    smoothed Torricelli flow mu S sqrt(2 g) d / (d^2 + delta^2)^(1/4)."""
    h = sp.symbols("h1:4")
    u = sp.symbols("Q1:3")
    fa = sp.symbols("fa1:3")
    fs = sp.symbols("fs1:4")
    area, pipe, g, delta = (sp.Float(v) for v in (tt.TANK_AREA, 5e-5, 9.81, 1e-3))
    mu13, mu32, mu20 = (sp.Float(v) for v in tt.OUTFLOW)

    def q(mu, d):
        return mu * pipe * sp.sqrt(2 * g) * d / (d**2 + delta**2) ** sp.Rational(1, 4)

    q13, q32, q20 = q(mu13, h[0] - h[2]), q(mu32, h[2] - h[1]), q(mu20, h[1])
    field = sp.Matrix([u[0] + fa[0] - q13, u[1] + fa[1] + q32 - q20, q13 - q32]) / area
    rows = [sp.Matrix(h) + sp.Matrix(fs)]
    current = sp.Matrix(h)
    for _ in range(order):
        current = current.jacobian(h) * field
        rows.append(current)
    y = sp.Matrix.vstack(*rows)
    args = (*h, *u, *fa, *fs)
    return [sp.lambdify(args, y.jacobian(v), "numpy") for v in (h, fa, fs)]


def _points(n, seed):
    rng = np.random.default_rng(seed)
    h = np.stack(
        [rng.uniform(0.4, 0.6, n), rng.uniform(0.1, 0.25, n), rng.uniform(0.28, 0.4, n)], 1
    )
    return h, rng.uniform(0.0, tt.MAX_FLOW, (n, 2))


@pytest.mark.parametrize("order", [0, 1, 2])
def test_output_map_jacobians_match_sympy(order):
    refs = sympy_output_map(order)
    system = tt.ThreeTank()
    for x, u in zip(*_points(4, order)):
        args = (*x, *u, 0, 0, 0, 0, 0)
        got = geo.output_jacobians(system, jnp.asarray(x), jnp.asarray(u), order=order)
        for mine, ref in zip(got, refs):
            ref = np.asarray(ref(*args), dtype=float)
            # float64 against SymPy's float evaluation: rounding only
            np.testing.assert_allclose(mine, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def _min_angle(v, span):
    if span.shape[1] == 0 or np.linalg.norm(span) == 0:
        return np.pi / 2
    return float(scipy.linalg.subspace_angles(v[:, None], span).min())


@pytest.mark.parametrize("variant", ["paper", "decoupled"])
def test_isolability_angles_match_scipy_on_the_sympy_map(variant):
    c_fun, fa_fun, fs_fun = sympy_output_map(2)
    system = tt.ThreeTank()
    for x, u in zip(*_points(3, 7)):
        args = (*x, *u, 0, 0, 0, 0, 0)
        c, fa, fs = (np.asarray(f(*args), dtype=float) for f in (c_fun, fa_fun, fs_fun))
        sig = np.concatenate([fa, fs], axis=1)
        got = geo.isolability_at(system, jnp.asarray(x), jnp.asarray(u), order=2, variant=variant)
        for i in range(sig.shape[1]):
            residue = np.delete(sig, i, axis=1)
            if variant == "decoupled":
                residue = np.concatenate([residue, c], axis=1)
            # an angle that is zero in exact arithmetic comes out at rounding level
            assert float(got.angles[i]) == pytest.approx(_min_angle(sig[:, i], residue), abs=1e-7)


def test_every_fault_is_isolable_from_the_levels_and_their_rates():
    # pumps enter only the rates of their own tanks, the sensors only the levels: the
    # signatures are orthogonal, every angle 90 deg (paper variant)
    system = tt.ThreeTank()
    x, u = tt.initial_state(), jnp.array([4e-5, 2e-5])
    got = geo.isolability_at(system, x, u, order=1)
    np.testing.assert_allclose(np.degrees(got.angles), 90.0, atol=1e-9)
    assert bool(got.isolable().all())


def test_the_model_is_consistent_and_its_products_exact():
    system = tt.ThreeTank()
    validate_system(system)
    x, u = _points(1, 3)
    check_model_products(system, jnp.asarray(x[0]), jnp.asarray(u[0]), jnp.array([1e-6, -2e-6]))


def test_the_steady_flows_hold_the_levels_still():
    system = tt.ThreeTank()
    levels = jnp.array([0.5, 0.2, system.consistent_middle(0.5, 0.2)])
    dx = system.dynamics(levels, system.steady_inflows(levels), jnp.zeros(2))
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)


def test_water_is_conserved_through_the_simulator():
    # A (h1 + h2 + h3) changes only by what the pumps deliver minus T2's outflow
    run = tt.run_scenario("demo", horizon=300.0)
    a = run.trajectory.arrays()
    system = run.system
    out = np.asarray(jax.vmap(system.flows)(jnp.asarray(a["x"])))[:, 2]
    # the pumps' flows are held over each step (zero-order hold), T2's outflow is smooth:
    # a rectangle for one, the trapezoid for the other (error ~ dt^2 / 12 |q20''| per step)
    dt = np.diff(a["t"])
    pumped = a["u_applied"][:-1].sum(axis=1) * dt
    drained = 0.5 * (out[1:] + out[:-1]) * dt
    volume = float(system.area) * a["x"].sum(axis=1)
    integral = np.concatenate([[0.0], np.cumsum(pumped - drained)])
    np.testing.assert_allclose(volume - volume[0], integral, atol=1e-9)


def test_scenarios_and_their_faults():
    with pytest.raises(ValueError, match="unknown scenario 'B': expected one of nominal, demo"):
        tt.scenario("B")
    demo = tt.scenario("demo")
    assert np.asarray(demo.eta(700.0)).tolist() == [0.6, 1.0]
    assert np.asarray(demo.fs(1000.0)).tolist() == [0.0, 0.0, 0.02]
    assert np.asarray(demo.fs(1600.0)).tolist() == [0.0, 0.0, 0.0]


def test_simulate_threetank_writes_the_telemetry_contract(tmp_path):
    from typer.testing import CliRunner

    from helpers import cli_said
    from mirrorfdi.cli._app import app

    runner = CliRunner()
    out = tmp_path / "demo"
    args = ["simulate", "threetank", "--scenario", "demo", "--horizon", "120", "--out", str(out)]
    result = runner.invoke(app, [*args, "--telemetry-rate", "1"])
    assert result.exit_code == 0, result.output
    import pyarrow.csv

    table = pyarrow.csv.read_csv(out / "telemetry.csv")
    assert table.column_names == ["t", "h1", "h2", "h3", "Q1", "Q2"]
    assert table.num_rows == 121 and table["t"].to_pylist()[:2] == [0.0, 1.0]
    with np.load(out / "truth.npz") as truth, np.load(out / "trajectory.npz") as traj:
        assert set(truth) == {"t", "eta", "fa", "fs", "x"}
        # the file is the run, every 10th sample of 0.1 s
        np.testing.assert_array_equal(table["h3"].to_numpy(), traj["y"][::10, 2])
        np.testing.assert_array_equal(truth["eta"], traj["eta"][::10])
    for bad, said in [
        (["--scenario", "B"], "--scenario B: the threetank case study has nominal, demo"),
        (["--wheel-momentum"], "--wheel-momentum: options of the spacecraft's model"),
    ]:
        result = runner.invoke(app, ["simulate", "threetank", *bad, "--out", str(tmp_path / "x")])
        assert result.exit_code != 0 and said in cli_said(result), cli_said(result)
        assert not (tmp_path / "x").exists()


@pytest.mark.slow  # 130 s: 13 records of 1800 s; make demo runs the same reproduction
def test_the_reproduction_diagnoses_the_demo_through_the_case_file(tmp_path):
    """`reproduce threetank` with MD alone: the isolability and the generic diagnosis of the
    demo scenario by hypotheses (the case file's) and by thresholds (the reference), scored
    against its truth (the figures docs/threetank.md prints)."""
    import json

    from typer.testing import CliRunner

    from helpers import cli_said
    from mirrorfdi.cli._app import app

    out = tmp_path / "rep"
    result = CliRunner().invoke(
        app, ["reproduce", "threetank", "--methods", "md", "--out", str(out)]
    )
    assert result.exit_code == 0, cli_said(result)
    data = json.loads((out / "comparison.json").read_text())
    hypotheses, thresholds = data["demo"]["runs"]
    assert (hypotheses["method"], thresholds["method"]) == ("md", "md:thresholds")
    assert (hypotheses["detected"], hypotheses["wrongly_isolated"]) == (2, [])
    assert hypotheses["false_alarms"] == 0 and round(hypotheses["max_delay_s"]) == 120
    assert (thresholds["detected"], thresholds["wrongly_isolated"]) == (2, ["pump 2"])
    assert round(thresholds["max_delay_s"]) == 444
    said = json.loads((out / "demo" / "md" / "diagnosis.json").read_text())
    assert said["case"] == "three-tank benchmark"
    assert said["isolated"] == ["pump 1", "level 3"]
    for name in ("report.md", "events.png", "isolability/angles.png", "demo/md/report.md"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "demo" / "md" / "hypotheses.png").stat().st_size > 0


def test_the_demos_pump_and_sensor_faults_are_isolated_by_hypotheses(tmp_path):
    """`diagnose --system threetank` on the demo telemetry (pump 1 at 60 % from 600 s,
    level 3 +2 cm over [900, 1500] s, 0.5 mm noise): the case file isolates by fault
    hypotheses, and finds both faults and no other channel (91 s after level 3's onset,
    120 s after pump 1's, as docs/threetank.md prints)."""
    import json

    from typer.testing import CliRunner

    from helpers import cli_said
    from mirrorfdi.cli._app import app

    runner = CliRunner()
    sim = tmp_path / "sim"
    result = runner.invoke(
        app,
        ["simulate", "threetank", "--scenario", "demo", "--noise", "5e-4", "--out", str(sim)],
    )
    assert result.exit_code == 0, cli_said(result)
    out = tmp_path / "diag"
    args = ["diagnose", str(sim / "telemetry.csv"), "--system", "threetank", "--out", str(out)]
    result = runner.invoke(app, [*args, "--truth", str(sim / "truth.npz")])
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((out / "diagnosis.json").read_text())
    assert said["isolation"]["mode"] == "hypotheses" and said["isolation"]["hypotheses"] == 16
    assert said["isolated"] == ["pump 1", "level 3"], said["events"]
    per = said["metrics"]["channels"]
    assert per["pump 1"]["detected"] == 1 and per["level 3"]["detected"] == 1
    assert [round(per[c]["delays_s"][0]) for c in ("pump 1", "level 3")] == [120, 91]
    assert sum(v["false_alarms"] for v in per.values()) == 0
    pump = [e["size"] for e in said["events"] if e["channel"] == "pump 1"]
    assert all(abs(s - 0.6) < 0.05 for s in pump)
    (bias,) = [e["size"] for e in said["events"] if e["channel"] == "level 3"]
    assert abs(bias - 0.02) < 0.005
