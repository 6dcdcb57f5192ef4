"""Held-out comparison of the observer's feature maps (docs/learning.md).

Co-simulates the case-study MD observer on random scenarios it was not trained on (seed 99
of `fault_distribution`, 60 s, measurement noise 1e-4) with the fixed features and with the
learned features of each trained folder given, and prints the fault-estimate RMSE averaged
over the runs. Run:

    .venv/bin/python benchmarks/learned_vs_fixed.py [--runs 32] [TRAINED_DIR ...]

(no folder: the estimators shipped with the package).
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from mirrorfdi.casestudies import spacecraft as sc  # noqa: E402
from mirrorfdi.observers import from_trajectory  # noqa: E402
from mirrorfdi.simulation import simulate  # noqa: E402
from mirrorfdi.systems import sample_scenarios  # noqa: E402


def evaluate(observer, scenarios, n_runs):
    system = sc.Spacecraft()

    @jax.jit
    def run(scenario):
        return simulate(
            system,
            sc.AttitudePD(system),
            scenario,
            sc.initial_state(system),
            dt=sc.DT,
            n_steps=round(sc.HORIZON / sc.DT),
            observer=observer,
            save_every=10,
            noise=sc.measurement_noise(1e-4, 1e-4),
            key=jax.random.key(3),
        )

    traj = jax.vmap(run)(scenarios)
    fa, fs = [], []
    for i in range(n_runs):
        one = jax.tree.map(lambda a, i=i: a[i], traj)
        est = from_trajectory(system, observer, one).raise_if_diverged()
        fa.append(np.sqrt(np.mean((np.asarray(est.fa_hat) - np.asarray(one.fa)) ** 2)))
        fs.append(np.sqrt(np.mean((np.asarray(est.fs_hat) - np.asarray(one.fs)) ** 2)))
    return {
        "fa_rmse_N_m": float(np.mean(fa)),
        "fs_rmse_rad": float(np.mean(fs)),
        "fa_rmse_per_run": [float(v) for v in fa],
        "fs_rmse_per_run": [float(v) for v in fs],
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trained", nargs="*", type=Path)
    parser.add_argument("--runs", type=int, default=32)
    args = parser.parse_args()
    system = sc.Spacecraft()
    scenarios = sample_scenarios(99, args.runs, 4, 3, sc.HORIZON, sc.fault_distribution())
    variants = {"fixed": sc.observer(system, "md", "fixed")}
    for folder in args.trained or [None]:
        label = "learned (shipped)" if folder is None else f"learned ({folder})"
        variants[label] = sc.observer(system, "md", "learned", trained=folder)
    results = {}
    for label, observer in variants.items():
        start = time.perf_counter()
        results[label] = evaluate(observer, scenarios, args.runs)
        print(
            f"{label:>40}: fa RMSE {results[label]['fa_rmse_N_m']:.3e} N m, "
            f"fs RMSE {results[label]['fs_rmse_rad']:.3e} rad "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
