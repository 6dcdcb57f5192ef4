"""`mirrorfdi diagnose` on telemetry like a real spacecraft's (docs/decisions.md, "Real telemetry").

The plant is the case study's with wheel momentum (the wheels' tachometer speeds recorded),
the control loop at 100 Hz with a zero-order hold, the start (0.01, -0.008, 0.006) rad off
the reference, white noise of 1e-4 rad and rad/s, telemetry at 100 Hz written as the CSV
`mirrorfdi simulate --telemetry-rate 100` writes, and each file diagnosed by `diagnose` as an
operator would run it: thresholds calibrated on fault-free runs that match the file, the
noise estimated from the file, the control rate read off it. The cases:

- nominal, wheels from rest, 20 seeds: no alarm on any channel;
- nominal, wheel speeds drawn in +-300 rpm, 20 seeds: no alarm on any channel;
- Scenario A and B, both wheel-speed cases, 5 seeds each: every faulty channel detected
  within 3 s, no alarm on a healthy channel, eta_hat of a faulty wheel within 0.1 of the
  truth from onset + 5 s to the end of its window;
- inertia +-5 %, axes tilted <= 1 deg, as above, 10 seeds: the same;
- and what the missing speeds cost: nominal (both wheel-speed cases) and B (+-300 rpm), 5
  seeds each, the wheel speeds left out of the file; and, as a control, Scenario A on the
  paper's own plant (no wheel momentum, control at every 1 ms step, no offset), 5 seeds;
- beyond the targets, Scenario A at +-300 rpm, 3 seeds each: telemetry at 20 Hz (the loop
  at 100 Hz), white noise of 0.01 and 0.1 rad/s on the tachometers, tachometers that read
  in steps of 0.1 rpm.

The mismatched plants draw each principal inertia uniformly within 5 % of the model's, each
wheel axis tilted uniformly by up to 1 deg in a random direction, and whether the wheels'
inertia is in the body's; their 10 seeds each run nominal, A and B, with the wheels from
rest on even seeds and drawn in +-300 rpm on odd ones. Settings were chosen on the cases of
``--seed-offset 1000``; the table of docs/decisions.md is of seed offset 0, apart from them.

Run: .venv/bin/python benchmarks/real_telemetry.py --out out/real [--methods md,ekf]
[--wheel-decisions auto,observer] [--quick] [--table] (about 20 minutes for both methods and
both wheel decisions on 2 cores; --quick: 2 seeds per case; --table: only print the table
of OUT/results.json; a rerun resumes where it stopped).
"""

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.csv  # noqa: E402

from mirrorfdi.casestudies import spacecraft as sc  # noqa: E402
from mirrorfdi.casestudies.spacecraft import _reproduce as rep  # noqa: E402

OFFSET = (0.01, -0.008, 0.006)  # rad
NOISE = 1e-4  # rad, rad/s
SPIN_RPM = 300.0
DETECT_WITHIN_S = 3.0
ETA_WITHIN = 0.1
#: (label, scenario, wheels, mismatch, seeds, wheel speeds in the file[, telemetry options])
CASES = [
    ("nominal, wheels from rest", "nominal", "rest", False, 20, True),
    ("nominal, wheels +-300 rpm", "nominal", "spin", False, 20, True),
    ("A, wheels from rest", "A", "rest", False, 5, True),
    ("A, wheels +-300 rpm", "A", "spin", False, 5, True),
    ("B, wheels from rest", "B", "rest", False, 5, True),
    ("B, wheels +-300 rpm", "B", "spin", False, 5, True),
    ("nominal, mismatched plant", "nominal", "alternate", True, 10, True),
    ("A, mismatched plant", "A", "alternate", True, 10, True),
    ("B, mismatched plant", "B", "alternate", True, 10, True),
    # what the missing speeds cost: the same plants, the wheel speeds left out of the file
    ("nominal, wheels from rest, no speeds in the file", "nominal", "rest", False, 5, False),
    ("nominal, wheels +-300 rpm, no speeds in the file", "nominal", "spin", False, 5, False),
    ("B, wheels +-300 rpm, no speeds in the file", "B", "spin", False, 5, False),
    # the control: the paper's own plant (no wheel momentum, control at every 1 ms step, the
    # start on the reference), which no wheel speeds can describe
    ("A, the paper's plant", "A", "paper", False, 5, False),
    # beyond the targets: telemetry slower than the loop, noisy or quantised tachometers
    ("A, +-300 rpm, telemetry at 20 Hz", "A", "spin", False, 3, True, {"every": 50}),
    ("A, +-300 rpm, tachometer noise 0.01 rad/s", "A", "spin", False, 3, True,
     {"speed_noise": 0.01}),
    ("A, +-300 rpm, tachometer noise 0.1 rad/s", "A", "spin", False, 3, True,
     {"speed_noise": 0.1}),
    ("A, +-300 rpm, tachometers in 0.1 rpm steps", "A", "spin", False, 3, True,
     {"step_rpm": 0.1}),
]  # fmt: skip


def plant_of(rng, mismatch: bool):
    """The simulated spacecraft, and what was drawn."""
    if not mismatch:
        return sc.Spacecraft(wheel_momentum=True), {}
    scale = rng.uniform(0.95, 1.05, 3)
    axes = np.asarray(sc.wheel_axes())
    v = rng.standard_normal((3, 4))
    v -= axes * np.sum(v * axes, axis=0, keepdims=True)
    v /= np.linalg.norm(v, axis=0, keepdims=True)
    tilt = np.radians(rng.uniform(0.0, 1.0, 4))
    counted = bool(rng.integers(2))
    plant = sc.Spacecraft(
        wheel_momentum=True,
        inertia=np.diag(np.asarray(sc.INERTIA_DIAG) * scale),
        axes=np.cos(tilt) * axes + np.sin(tilt) * v,
        wheels_in_inertia=counted,
    )
    drawn = {
        "inertia_scale": scale.round(4).tolist(),
        "axis_tilt_deg": np.degrees(tilt).round(3).tolist(),
        "wheels_in_inertia": counted,
    }
    return plant, drawn


def make_file(
    folder: Path,
    scenario: str,
    wheels: str,
    mismatch: bool,
    seed: int,
    speeds: bool = True,
    options: dict | None = None,
):
    """Simulate one case and write its telemetry.csv and truth.npz, as `mirrorfdi simulate`
    does (without the wheel speeds unless ``speeds``; ``options``: ``every`` samples of 1 ms
    between telemetry rows (10), ``speed_noise`` rad/s of white noise on the speeds,
    ``step_rpm`` their resolution); returns the two paths and what was drawn."""
    options = options or {}
    rng = np.random.default_rng([seed, {"nominal": 0, "A": 1, "B": 2}[scenario], mismatch])
    if wheels == "paper":
        run = sc.run_scenario(scenario, noise_std=NOISE, seed=seed)
        return _write(folder, run.system, run.trajectory, speeds, {})
    spin = wheels == "spin" or (wheels == "alternate" and seed % 2 == 1)
    speed0 = rng.uniform(-1.0, 1.0, 4) * SPIN_RPM * 2 * math.pi / 60 if spin else np.zeros(4)
    plant, drawn = plant_of(rng, mismatch)
    run = sc.run_scenario(
        scenario,
        noise_std=NOISE,
        seed=seed,
        control_rate=100.0,
        attitude_offset=jnp.asarray(OFFSET),
        wheel_speed0=jnp.asarray(speed0),
        plant=plant,
    )
    drawn["wheel_speed0_rpm"] = (speed0 * 60 / (2 * math.pi)).round(1).tolist()
    return _write(folder, plant, run.trajectory, speeds, drawn, options, seed)


def _write(folder, plant, trajectory, speeds, drawn, options=None, seed=0):
    options = options or {}
    columns, truth = sc.operator_telemetry(
        plant,
        trajectory,
        options.get("every", 10),
        wheel_speed_noise=options.get("speed_noise", 0.0),
        seed=seed,
    )
    if "step_rpm" in options:
        step = options["step_rpm"] * 2 * math.pi / 60
        for c in [c for c in columns if c.startswith("wheel_speed_")]:
            columns[c] = step * np.round(columns[c] / step)
    if not speeds:
        columns = {k: v for k, v in columns.items() if not k.startswith("wheel_speed_")}
    folder.mkdir(parents=True, exist_ok=True)
    pyarrow.csv.write_csv(pa.table(columns), folder / "telemetry.csv")
    np.savez_compressed(folder / "truth.npz", **truth)
    return folder / "telemetry.csv", folder / "truth.npz", drawn


def score(result: dict, estimates: Path, truth: Path) -> dict:
    """The targets' values for one diagnosed file."""
    det = result["metrics"]["detection"]
    delays = {
        name: m["max_delay_s"] if not m["missed"] else math.inf
        for name, m in det["channels"].items()
        if m["windows"]
    }
    est, tr = np.load(estimates), np.load(truth)
    t, eta = est["t"], tr["eta"]

    def eta_errors(eta_hat):
        out = {}
        for j in range(4):
            lossy = eta[:, j] != 1.0
            if lossy.any():
                onset, end = t[lossy][0], t[lossy][-1]
                w = (t >= onset + rep.SETTLE_S) & (t <= end)
                out[f"wheel {j + 1}"] = float(np.abs(eta_hat[w, j] - eta[w, j]).max())
        return out

    eta_error = eta_errors(est["eta_hat"])
    return {
        "false_alarms": det["false_alarms"],
        "alarmed": result["isolated"],
        "max_delay_s": max(delays.values(), default=None),
        "delays_s": delays,
        "eta_max_error": eta_error,
        # both eta_hat of a file with wheel speeds, whichever the decisions rested on
        "eta_max_error_by_source": {
            name: eta_errors(est[key])
            for name, key in (
                ("observer", "eta_hat_observer"),
                ("wheel speeds", "eta_hat_wheel_speed"),
            )
            if key in est.files
        },
        "met": det["false_alarms"] == 0
        and all(d <= DETECT_WITHIN_S for d in delays.values())
        and all(e <= ETA_WITHIN for e in eta_error.values()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--methods", default="md")
    parser.add_argument(
        "--wheel-decisions", default="auto", help="auto, observer or both (comma-separated)"
    )
    parser.add_argument("--seed-offset", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="2 seeds per case")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per case")
    parser.add_argument("--cases", default=None, help="comma-separated case indices")
    parser.add_argument(
        "--table", action="store_true", help="only print the table of OUT/results.json"
    )
    args = parser.parse_args(argv)
    methods = args.methods.split(",")
    sources = args.wheel_decisions.split(",")
    variants = [(m, w) for m in methods for w in sources]
    cases = list(enumerate(CASES))
    if args.cases:
        keep = {int(c) for c in args.cases.split(",")}
        cases = [(i, c) for i, c in cases if i in keep]
    args.out.mkdir(parents=True, exist_ok=True)
    results_path = args.out / "results.json"
    rows = json.loads(results_path.read_text()) if results_path.is_file() else []
    if args.table:
        print(table(rows, variants))
        return 0
    done = {(r["case"], r["seed"], r["method"], r["wheel_decisions"]) for r in rows}
    cache = args.out / "calibrations"
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for index, (label, scenario, wheels, mismatch, seeds, speeds, *more) in cases:
            options = more[0] if more else {}
            for k in range(2 if args.quick else args.seeds or seeds):
                seed = args.seed_offset + k
                # without speeds in the file the wheel decisions can only be the observer's
                wanted = variants if speeds else [(m, "auto") for m in methods]
                todo = [v for v in wanted if (label, seed, *v) not in done]
                if not todo:
                    continue
                folder = Path(tmp) / f"case{index}-{seed}"
                csv, truth, drawn = make_file(
                    folder, scenario, wheels, mismatch, seed, speeds, options
                )
                for method, source in todo:
                    out = folder / f"{method}-{source}"
                    t0 = time.perf_counter()
                    result = sc.diagnose(
                        csv,
                        out,
                        method=method,
                        truth=truth,
                        calibration_cache=cache,
                        wheel_decisions=source,
                    )
                    row = {
                        "case": label,
                        "seed": seed,
                        "method": method,
                        "wheel_decisions": source,
                        "wheel_decisions_used": result["model"]["wheel_decisions"],
                        "drawn": drawn,
                        "wall_s": time.perf_counter() - t0,
                        "calibration_cached": result["calibration_cached"],
                        "thresholds": result["thresholds"],
                        **score(result, out / "estimates.npz", truth),
                    }
                    rows.append(row)
                    results_path.write_text(json.dumps(rows, indent=1) + "\n")
                    print(
                        f"[{time.perf_counter() - start:6.0f} s] {label} seed {seed} "
                        f"{method}/{source}: met {row['met']}, false alarms {row['false_alarms']} "
                        f"{row['alarmed']}, delay {row['max_delay_s']}, eta "
                        f"{ {k: round(v, 3) for k, v in row['eta_max_error'].items()} }",
                        flush=True,
                    )
    print(table(rows, variants))
    return 0


def table(rows: list[dict], variants) -> str:
    """The Markdown table of docs/decisions.md: per case, method and what the wheel
    decisions rested on (what `auto` chose, or what was asked), the runs meeting every target,
    the false alarms (and the runs with any), the largest detection delay and the largest eta
    error in the target's span."""
    lines = [
        "| case | method | wheel decisions | runs met | false alarms (runs) | "
        "largest delay (s) | largest eta error |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for label, _, _, _, _, speeds, *_ in CASES:
        for method, source in variants:
            if not speeds and source != "auto":
                continue  # the same runs: without speeds only the observer can decide
            mine = [
                r
                for r in rows
                if r["case"] == label and r["method"] == method and r["wheel_decisions"] == source
            ]
            if not mine:
                continue
            used = sorted({r["wheel_decisions_used"] for r in mine})
            if source != "auto":
                used = [f"{source} (asked)"]
            delays = [r["max_delay_s"] for r in mine if r["max_delay_s"] is not None]
            errors = [e for r in mine for e in r["eta_max_error"].values()]
            false = sum(r["false_alarms"] for r in mine)
            lines.append(
                f"| {label} | {method.upper()} | {', '.join(used)} | "
                f"{sum(r['met'] for r in mine)} / {len(mine)} | "
                f"{false} ({sum(r['false_alarms'] > 0 for r in mine)}) | "
                + (f"{max(delays):.2f}" if delays else "–")
                + " | "
                + (f"{max(errors):.3g}" if errors else "–")
                + " |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
