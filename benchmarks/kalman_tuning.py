"""Tuning grid of the augmented-state Kalman filters' random-walk rates, on random training
scenarios that neither Scenario A nor B is among.

Grid: q_eta in {1e-3, 1e-2, 1e-1, 1} and q_fs in {1e-4, 1e-3, 1e-2} per second (the other
settings as `spacecraft._reproduce.KALMAN`), scored by the actuator-fault RMSE over the RMS of
the true actuator faults plus the same for the sensor faults (each over all runs and
channels: dimensionless, so neither unit decides). Runs: `sample_scenario` with
the case study's `fault_distribution`, seeds 100..100+N-1, 30 s, noise 1e-4. The EKF and UKF
share the model (the UKF is scored; on Scenarios A and B both agree to three digits).

    .venv/bin/python benchmarks/kalman_tuning.py [--runs 4] [--out benchmarks/kalman_tuning.json]
"""

import argparse
import itertools
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mirrorfdi.casestudies import spacecraft as sc  # noqa: E402
from mirrorfdi.casestudies.spacecraft import _reproduce as rep  # noqa: E402
from mirrorfdi.observers import AugmentedUKF, from_trajectory  # noqa: E402
from mirrorfdi.simulation import simulate  # noqa: E402
from mirrorfdi.systems import sample_scenario  # noqa: E402

Q_ETA = (1e-3, 1e-2, 1e-1, 1.0)  # the rest of `q` is read from KALMAN
Q_FS = (1e-4, 1e-3, 1e-2)
HORIZON = 30.0


def score_runs(q_eta, q_fs, scenarios, system, controller):
    q = np.asarray(rep.KALMAN["q"], dtype=float).copy()
    q[6:10], q[10:13] = q_eta, q_fs
    ukf = AugmentedUKF(
        x_hat0=sc.observer_initial_state(system),
        P0=jnp.asarray(rep.KALMAN["P0"]),
        q=jnp.asarray(q),
        R=jnp.asarray(rep.KALMAN["R"]),
    )
    fa, fs, fa_true, fs_true = [], [], [], []
    for i, scenario in enumerate(scenarios):
        traj = simulate(
            system,
            controller,
            scenario,
            sc.initial_state(system),
            dt=sc.DT,
            n_steps=round(HORIZON / sc.DT),
            noise=sc.measurement_noise(rep.NOISE_STD, rep.NOISE_STD),
            key=jax.random.key(500 + i),
            observer=ukf,
            save_every=10,
        )
        run = from_trajectory(system, ukf, traj)
        fa.append(float(jnp.mean((run.fa_hat - traj.fa) ** 2)))
        fs.append(float(jnp.mean((run.fs_hat - traj.fs) ** 2)))
        fa_true.append(float(jnp.mean(traj.fa**2)))
        fs_true.append(float(jnp.mean(traj.fs**2)))
    return tuple(float(np.sqrt(np.mean(v))) for v in (fa, fs, fa_true, fs_true))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/kalman_tuning.json"))
    args = parser.parse_args()
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    scenarios = [
        sample_scenario(jax.random.key(100 + i), 4, 3, HORIZON, sc.fault_distribution())
        for i in range(args.runs)
    ]
    rows = []
    start = time.perf_counter()
    for q_eta, q_fs in itertools.product(Q_ETA, Q_FS):
        fa, fs, fa_rms, fs_rms = score_runs(q_eta, q_fs, scenarios, system, controller)
        rows.append({"q_eta": q_eta, "q_fs": q_fs, "fa_rmse": fa, "fs_rmse": fs,
                     "fa_true_rms": fa_rms, "fs_true_rms": fs_rms,
                     "score": fa / fa_rms + fs / fs_rms})  # fmt: skip
        print(
            f"q_eta {q_eta:g} q_fs {q_fs:g}: fa {fa * 1e3:.3f} mN m, fs {fs * 1e3:.3f} mrad, "
            f"score {rows[-1]['score']:.4f} (true RMS {fa_rms * 1e3:.3f} mN m, "
            f"{fs_rms * 1e3:.3f} mrad)"
        )
    best = min(rows, key=lambda r: r["score"])
    result = {
        "grid": rows,
        "best": best,
        "runs": args.runs,
        "horizon_s": HORIZON,
        "wall_s": time.perf_counter() - start,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"best: q_eta {best['q_eta']:g}, q_fs {best['q_fs']:g} (score {best['score']:.3f})")


if __name__ == "__main__":
    main()
