"""Tuning grid of the augmented-state Kalman filters, on random training scenarios that
neither Scenario A nor B is among.

Grid (the other settings as `spacecraft._reproduce.KALMAN`): the initial variance of the
sensor-fault states p0_fs in {1e-4, 1e-8} rad^2 (1e-4 says "a sensor may be 10 mrad off at
the start", as much as the attitude itself; 1e-8 says "the sensors start healthy", the
adaptive observers' prior: zero weights, frozen over the warm-up), the random-walk rates of
eta q_eta in {1e-3, 1e-2, 1e-1, 1} per second and of the sensor faults q_fs in {1e-8, 1e-6,
1e-4, 1e-2} rad^2 per second, and the rates' process noise q_rate in {1e-10, 1e-8}
(rad/s)^2 per second. Scored by the actuator-fault RMSE over the RMS of the true actuator
faults plus the same for the sensor faults (each over all runs and channels: dimensionless,
so neither unit decides). Runs: `sample_scenario` with the case study's
`fault_distribution`, seeds 100..100+N-1, 30 s, noise 1e-4. The EKF and UKF share the model
(the UKF is scored; on Scenarios A and B both agree to three digits).

    .venv/bin/python benchmarks/kalman_tuning.py [--runs 8] [--out benchmarks/kalman_tuning.json]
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

#: name: (which diagonal, which entries of z = (theta, theta_dot, eta, fs), values)
GRID = {
    "p0_fs": ("P0", slice(10, 13), (1e-4, 1e-8)),
    "q_eta": ("q", slice(6, 10), (1e-3, 1e-2, 1e-1, 1.0)),
    "q_fs": ("q", slice(10, 13), (1e-8, 1e-6, 1e-4, 1e-2)),
    "q_rate": ("q", slice(3, 6), (1e-10, 1e-8)),
}
HORIZON = 30.0


def settings(**values) -> dict:
    """`KALMAN` with the named grid entries replaced (lists, JSON-ready)."""
    out = {k: np.asarray(v, dtype=float).copy() for k, v in rep.KALMAN.items()}
    for name, value in values.items():
        which, entries, _ = GRID[name]
        out[which][entries] = value
    return {k: v.tolist() for k, v in out.items()}


def score_runs(kalman, scenarios, system, controller):
    ukf = AugmentedUKF(
        x_hat0=sc.observer_initial_state(system), **{k: jnp.asarray(v) for k, v in kalman.items()}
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
    parser.add_argument("--runs", type=int, default=8)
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
    names = list(GRID)
    combos = list(itertools.product(*(GRID[n][2] for n in names)))
    for k, combo in enumerate(combos, 1):
        values = dict(zip(names, combo))
        fa, fs, fa_rms, fs_rms = score_runs(settings(**values), scenarios, system, controller)
        rows.append({**values, "fa_rmse": fa, "fs_rmse": fs,
                     "fa_true_rms": fa_rms, "fs_true_rms": fs_rms,
                     "score": fa / fa_rms + fs / fs_rms})  # fmt: skip
        print(
            f"[{k}/{len(combos)}] "
            + " ".join(f"{n} {v:g}" for n, v in values.items())
            + f": fa {fa * 1e3:.3f} mN m, fs {fs * 1e3:.3f} mrad, score {rows[-1]['score']:.4f}",
            flush=True,
        )
    best = min(rows, key=lambda r: r["score"])
    result = {
        "grid": rows,
        "best": best,
        "best_settings": settings(**{n: best[n] for n in names}),
        "runs": args.runs,
        "horizon_s": HORIZON,
        "true_rms": {"fa_N_m": best["fa_true_rms"], "fs_rad": best["fs_true_rms"]},
        "wall_s": time.perf_counter() - start,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print("best: " + " ".join(f"{n} {best[n]:g}" for n in names) + f" (score {best['score']:.3f})")


if __name__ == "__main__":
    main()
