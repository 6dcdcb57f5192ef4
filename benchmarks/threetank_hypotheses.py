"""Isolation by fault hypotheses on the three-tank benchmark: the residual's window and the
hypotheses' sensor rate, chosen on the demo and random draws.

Each record (the demo scenario, then `random_scenario` draws from ``--first-seed``) has one
pump's loss and one level sensor's bias with the sensors' 0.5 mm noise, at the case's 10 Hz.
For each sensor rate (the all-channel estimator's, 40 times slower than the actuators', or
the actuators' own) every hypothesis of at most two channels is observed once; for each
window the fit threshold is calibrated on 6 fault-free runs as `diagnose` calibrates it,
and the script reports per record which faults were isolated after which delay, and which
healthy channel was isolated for longer than a dwell (outside the grace after that
channel's own fault). Run:

    .venv/bin/python benchmarks/threetank_hypotheses.py [--draws 6] [--first-seed 100]
"""

import argparse
import json

import numpy as np

import mirrorfdi

mirrorfdi.enable_x64()

from mirrorfdi.casestudies import threetank  # noqa: E402
from mirrorfdi.decisions import dwell_peaks  # noqa: E402
from mirrorfdi.diagnosis import (  # noqa: E402
    build_estimator,
    decision_settings,
    estimator_settings,
    load_case,
    nominal_run,
    simulated_record,
)
from mirrorfdi.diagnosis._hypotheses import (  # noqa: E402
    fault_hypotheses,
    fit_statistic,
    minimal_diagnoses,
    observe_hypotheses,
)


def records(first_seed: int, draws: int):
    """(label, t, y, u, active (N, 5)) of the demo and the draws."""
    out = []
    for seed in [None, *range(first_seed, first_seed + draws)]:
        faults = threetank.scenario("demo") if seed is None else threetank.random_scenario(seed)[0]
        run = threetank.run_scenario(
            "demo", faults=faults, noise_std=threetank.NOISE_STD, seed=0 if seed is None else seed
        )
        a = run.trajectory.arrays()
        active = np.concatenate([a["eta"] != 1.0, a["fs"] != 0.0], axis=1)
        out.append(("demo" if seed is None else f"seed {seed}", a["t"], a["y"], a["u_cmd"], active))
    return out


def score(t, isolated, active, names, dwell, grace):
    """Isolation delays of the true faults and the healthy channels isolated too long."""
    step = t[1] - t[0]
    found, wrong = {}, {}
    for c, name in enumerate(names):
        act = active[:, c]
        hit = isolated[:, c] & act
        if act.any():
            onset = t[np.argmax(act)]
            found[name] = float(t[np.argmax(hit)] - onset) if hit.any() else None
        spurious = isolated[:, c] & ~act
        if act.any():
            end = t[len(act) - 1 - np.argmax(act[::-1])]
            spurious &= ~((t > end) & (t <= end + grace))
        if spurious.sum() * step > dwell:
            wrong[name] = float(spurious.sum() * step)
    return found, wrong


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=6)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--windows", default="5,10,20", help="fit windows in units of 1/lambda")
    parser.add_argument("--method", default="md")
    parser.add_argument(
        "--shares", default="0.001", help="relative fits: J_H <= share x J_none also fits"
    )
    parser.add_argument(
        "--holds",
        default="1",
        help="hold channels isolated this long (units of the window) over unexplained stretches",
    )
    parser.add_argument("--speedups", default="slow,equal", help="the hypotheses' sensor rates")
    args = parser.parse_args()
    case = load_case(threetank.CASE_FILE)
    s = estimator_settings(case, args.method)
    names = list(case.model.actuator_fault_names) + list(case.model.sensor_fault_names)
    hypotheses = fault_hypotheses(len(names), 2)
    data = records(args.first_seed, args.draws)
    n = len(data[0][1])
    fault_free = [simulated_record(case, n, 1, i, 0.0) for i in range(6)]
    table = {}
    for speedup_label, speedup in (
        ("sensors 40x slower", 1.0),
        ("sensors at the actuators' rate", None),
    ):
        dec = decision_settings(case, s.rate, "hypotheses")
        est = build_estimator(case, s, dec, nominal_run(case), threetank.DT)
        factor = s.adaptation_rate / s.sensor_adaptation_rate if speedup is None else speedup
        runs = [
            observe_hypotheses(est, t, y, u, hypotheses, sensor_speedup=factor)["r"]
            for _, t, y, u, _ in data
        ]
        free = [observe_hypotheses(est, t, y, u, ((),))["r"] for t, y, u in fault_free]
        grid = [
            (float(w), float(sh), float(hold))
            for w in args.windows.split(",")
            for sh in args.shares.split(",")
            for hold in args.holds.split(",")
        ]
        for w, share, hold in grid:
            window = w / s.rate
            peaks = [
                dwell_peaks(
                    t,
                    fit_statistic(t, r, est.output_noise, window).T,
                    dwell=dec.dwell_s,
                    arm_after=dec.arm_after_s,
                )[0]
                for (t, _, _), r in zip(fault_free, free)
            ]
            tau = max(dec.margin * max(peaks), float(case.model.n_outputs))
            rows = {}
            for (label, t, _, _, active), r in zip(data, runs):
                fit = fit_statistic(t, r, est.output_noise, window)
                confirmed = round(hold * window / float(t[1] - t[0]))
                isolated, _ = minimal_diagnoses(fit, hypotheses, len(names), tau, share, confirmed)
                isolated &= (t >= dec.arm_after_s)[:, None]
                found, wrong = score(t, isolated, active, names, dec.dwell_s, dec.grace_s)
                rises = int(np.sum(np.diff(isolated.astype(int), axis=0) == 1))
                rows[label] = {
                    "isolated_after_s": found,
                    "wrongly_isolated_s": wrong,
                    "alarm_onsets": rises,
                }
            delays = [d for row in rows.values() for d in row["isolated_after_s"].values()]
            hits = [d for d in delays if d is not None]
            key = f"{speedup_label}, window {w:g}/lambda, share {share:g}, hold {hold:g}"
            table[key] = {
                "fit_threshold": tau,
                "faults_isolated": f"{len(hits)}/{len(delays)}",
                "records_with_a_wrong_channel": sum(
                    bool(r["wrongly_isolated_s"]) for r in rows.values()
                ),
                "median_delay_s": float(np.median(hits)) if hits else None,
                "alarm_onsets": sum(r["alarm_onsets"] for r in rows.values()),
                "records": rows,
            }
            summary = {k: v for k, v in table[key].items() if k != "records"}
            print(key, json.dumps(summary), flush=True)
    print(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
