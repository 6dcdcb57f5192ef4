"""The measurements behind the case study's excitation gate on eta_hat (docs/decisions.md).

Every method (MD, GD with the learned features, EKF, UKF) on the 16 random tuning scenarios
(seed 7, 60 s, noise 1e-4 rad and rad/s), the scenarios the observer settings were chosen
on, never Scenario A or B. For each gate of the grid, each method's wheel thresholds are
calibrated as `mirrorfdi reproduce` does (its three fault-free noisy runs, the same dwell,
margin and floor), and the wheel decisions on the tuning scenarios are counted: false alarms
(events raised outside the wheel's loss window plus the 4 s grace: on these scenarios mostly
while other channels are faulty), missed windows (losses beyond the 0.05 band never in
alarm), the longest detection delay, and the mean |eta_hat - eta| while a wheel is lossy.
Also printed: the leak of other faults into a healthy wheel's estimate (RMS of fa_hat while
another wheel is lossy, median over the healthy wheels), which sets the scale of the gate:
at a torque RMS of leak / 0.05 it alone reads as a 0.05 change of effectiveness.

Run: .venv/bin/python benchmarks/eta_gate.py   (about 15 minutes on 2 cores)
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
from mirrorfdi.casestudies.spacecraft import _reproduce as rep  # noqa: E402
from mirrorfdi.decisions import calibrate_thresholds, detect, effectiveness  # noqa: E402
from mirrorfdi.observers import from_trajectory  # noqa: E402
from mirrorfdi.simulation import simulate  # noqa: E402
from mirrorfdi.systems import sample_scenarios  # noqa: E402

GATES = (0.0, 1.5e-3, 2e-3, 2.5e-3, 3e-3)  # N m
RUNS, WHEELS = 16, tuple("1234")
D = rep.DECISIONS


def tuning_runs(method, system):
    """(t, u, fa_hat, eta) of each tuning scenario."""
    scenarios = sample_scenarios(7, RUNS, 4, 3, sc.HORIZON, sc.fault_distribution())
    obs, controller = rep.method_observer(system, method), sc.AttitudePD(system)

    @jax.jit
    def run(scenario):
        return simulate(
            system,
            controller,
            scenario,
            sc.initial_state(system, controller.reference),
            dt=sc.DT,
            n_steps=round(sc.HORIZON / sc.DT),
            observer=obs,
            save_every=rep.SAVE_EVERY,
            noise=sc.measurement_noise(rep.NOISE_STD, rep.NOISE_STD, system=system),
            key=jax.random.key(3),
        )

    out = []
    for i in range(RUNS):  # one at a time: a batch of the filters is no faster on 2 cores
        traj = run(jax.tree.map(lambda a, i=i: a[i], scenarios))
        est = from_trajectory(system, obs, traj).raise_if_diverged()
        out.append(tuple(np.asarray(a) for a in (traj.t, est.u, est.fa_hat, traj.eta)))
    return out


def calibration_runs(method, system):
    """(t, u, fa_hat) of the fault-free runs that calibrate the method's thresholds."""
    obs = rep.method_observer(system, method)
    runs = []
    for seed in range(1000, 1003):
        a = rep.simulate_run(
            rep.RunSpec("nominal", method, True, seed), system, obs, horizon=sc.HORIZON
        )
        runs.append((a["t"], a["u"], a["fa_hat"]))
    return runs


def score(gate, calibration, runs):
    """The wheel decisions with eta_hat gated at ``gate`` (N m) instead of the shipped gate."""
    stats = np.stack(
        [
            np.abs(1 - effectiveness(t, u, f, **{**rep.ETA_SETTINGS, "min_excitation": gate}))
            for t, u, f in calibration
        ]
    )
    threshold = calibrate_thresholds(
        calibration[0][0],
        stats,
        dwell=D["dwell_s"],
        false_alarm_rate=D["false_alarm_rate_per_run"],
        margin=D["margin"],
        floor=D["actuator_floor"],
        arm_after=D["arm_after_s"],
    ).threshold
    false_alarms = missed = 0
    delays, errors = [], []
    for t, u, fa_hat, eta in runs:
        eta_hat = effectiveness(t, u, fa_hat, **{**rep.ETA_SETTINGS, "min_excitation": gate})
        events = detect(
            t,
            np.abs(1 - eta_hat),
            threshold,
            dwell=D["dwell_s"],
            clear_after=D["clear_after_s"],
            arm_after=D["arm_after_s"],
            channels=WHEELS,
        ).events
        for j, name in enumerate(WHEELS):
            lossy = eta[:, j] < 1.0 - 1e-9
            on = np.flatnonzero(lossy)
            span = (t[on[0]], t[on[-1]] + D["grace_s"]) if on.size else None
            mine = [e.detected_at for e in events if e.channel == name]
            inside = [s - span[0] for s in mine if span and span[0] <= s <= span[1]]
            false_alarms += len(mine) - len(inside)
            if on.size and (1.0 - eta[on, j]).max() > rep.ETA_BAND:
                errors.append(np.mean(np.abs(eta_hat[lossy, j] - eta[lossy, j])))
                if inside:
                    delays.append(min(inside))
                else:
                    missed += 1
    return threshold, false_alarms, missed, len(errors), max(delays), float(np.mean(errors))


def main():
    console, system = Console(), sc.Spacecraft()
    table = Table(title="Excitation gate on eta_hat: wheel decisions on 16 tuning scenarios")
    for column in (
        "method",
        "gate (mN m)",
        "thresholds",
        "false alarms",
        "missed",
        "longest delay (s)",
        "mean |eta_hat - eta|",
    ):
        table.add_column(column, no_wrap=True)
    for method in rep.METHODS:
        with console.status(f"{method}: simulating the tuning and calibration runs"):
            runs, calibration = tuning_runs(method, system), calibration_runs(method, system)
        if method == "md":
            leaks = []
            for t, _, fa_hat, eta in runs:
                other = (eta < 1.0 - 1e-9).any(axis=1) & (t > 5.0)
                for j in np.flatnonzero((eta >= 1.0 - 1e-9).all(axis=0)):
                    if other.any():
                        leaks.append(np.sqrt(np.mean(fa_hat[other, j] ** 2)))
            console.print(
                f"MD: healthy wheels' fa_hat RMS while another wheel is lossy, median "
                f"{1e3 * np.median(leaks):.3f} mN m over {len(leaks)} wheels"
            )
        for gate in GATES:
            thr, fa, miss, n, delay, err = score(gate, calibration, runs)
            table.add_row(
                method,
                f"{1e3 * gate:g}",
                "/".join(f"{x:.2f}" for x in thr),
                str(fa),
                f"{miss} of {n}",
                f"{delay:.2f}",
                f"{err:.4f}",
            )
    console.print(table)


if __name__ == "__main__":
    main()
