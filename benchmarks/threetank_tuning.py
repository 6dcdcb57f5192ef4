"""The three-tank estimator's adaptation rates and the sensor floor, chosen on random draws.

Each draw (`random_scenario`, seeds 100..) has one pump's loss and one level sensor's bias,
with the sensors' 0.5 mm noise. For each ratio of the actuator to the sensor adaptation rate
the script runs MD with the fixed features on every draw and reports the effectiveness and
sensor-estimate errors after the start, and the largest leak of the faults into the sensors
and the pump that are healthy (what the floors must stay above). Run:

    .venv/bin/python benchmarks/threetank_tuning.py [--draws 6] [--first-seed 100]
"""

import argparse
import dataclasses
import json

import numpy as np

import mirrorfdi

mirrorfdi.enable_x64()

from mirrorfdi.casestudies import threetank  # noqa: E402
from mirrorfdi.diagnosis import (  # noqa: E402
    build_estimator,
    decision_settings,
    estimator_settings,
    load_case,
    nominal_run,
)


def draw(seed: int):
    chosen, drawn = threetank.random_scenario(seed)
    run = threetank.run_scenario("demo", faults=chosen, noise_std=threetank.NOISE_STD, seed=seed)
    a = run.trajectory.arrays()
    return a, drawn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=6)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--ratios", default="1,4,10,20,40,100")
    parser.add_argument("--alphas", default="0.01", help="elastic-net alpha of MD")
    parser.add_argument("--method", default="md")
    parser.add_argument("--rates", default="0.1", help="contraction rates lambda (1/s)")
    args = parser.parse_args()
    case = load_case(threetank.CASE_FILE)
    base = estimator_settings(case, args.method)
    nominal = nominal_run(case)
    runs = [draw(s) for s in range(args.first_seed, args.first_seed + args.draws)]
    table = {}
    grid = [
        (float(lam), float(r), float(a))
        for lam in args.rates.split(",")
        for r in args.ratios.split(",")
        for a in args.alphas.split(",")
    ]
    for lam, ratio, alpha in grid:
        s = dataclasses.replace(
            base,
            rate=lam,
            adaptation_rate=lam / 4,
            sensor_adaptation_rate=lam / 4 / ratio,
            warmup=5 / lam,
            elastic_net=base.elastic_net | {"alpha": alpha},
        )
        dec = decision_settings(case, lam)
        est = build_estimator(case, s, dec, nominal, threetank.DT)
        eta_err, fs_err, leak, eta_leak = [], [], [], []
        for a, drawn in runs:
            r = est.observe(a["t"], a["y"], a["u_cmd"])
            after = a["t"] > dec.arm_after_s
            eta_err.append(np.sqrt(np.mean((r["eta_hat"] - a["eta"])[after] ** 2)))
            fs_err.append(np.sqrt(np.mean((r["fs_hat"] - a["fs"])[after] ** 2)))
            healthy = [i for i in range(3) if i != drawn["level"]]
            leak.append(np.abs(r["fs_hat"][after][:, healthy]).max())
            eta_leak.append(np.abs(1.0 - r["eta_hat"][after][:, 1 - drawn["pump"]]).max())
        label = f"rate {lam:g}, ratio {ratio:g}, alpha {alpha:g}"
        table[label] = {
            "eta_rmse": float(np.mean(eta_err)),
            "fs_rmse_cm": 100 * float(np.mean(fs_err)),
            "largest_leak_cm": 100 * float(np.max(leak)),
            "largest_eta_leak": float(np.max(eta_leak)),
        }
        print(f"{label}: {table[label]}", flush=True)
    print(json.dumps({"draws": [d for _, d in runs], "by_ratio": table}, indent=1))


if __name__ == "__main__":
    main()
