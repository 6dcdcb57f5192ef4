"""The dual form of the adaptation law against the primal one (docs/adaptation.md).

The case study's MD observer (learned features) co-simulated on Scenarios A and B, without
noise and with noise of 1e-4 (seed 1), and on the 8 random tuning scenarios of seed 7 with
noise (the scenarios the observer's settings were chosen on), 60 s each. For each run the
primal law at 16 sub-steps per 1 ms sample is the reference (the converged flow: the primal
and dual forms are one ODE in two coordinates); against it, the largest difference of the
actuator (mN m) and sensor (mrad) fault estimates of the primal law at its default 8
sub-steps, and of the dual form at 1 and 2 steps, with the wall time of each compiled run.

Run: .venv/bin/python benchmarks/dual_form.py   (about 15 minutes on 2 cores)
"""

import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
from mirrorfdi.observers import from_trajectory  # noqa: E402
from mirrorfdi.systems import sample_scenarios  # noqa: E402

VARIANTS = {
    "primal 16": (16, False),
    "primal 8": (8, False),
    "dual 1": (1, True),
    "dual 2": (2, True),
}


def runs():
    """(label, run_scenario keywords) of every case."""
    for name in ("A", "B"):
        yield f"{name} clean", dict(name=name)
        yield f"{name} noise", dict(name=name, noise_std=1e-4, seed=1)
    tuning = sample_scenarios(7, 8, 4, 3, sc.HORIZON, sc.fault_distribution())
    for i in range(8):
        faults = jax.tree.map(lambda a, i=i: a[i], tuning)
        yield f"tuning {i}", dict(name="nominal", faults=faults, noise_std=1e-4, seed=3)


def main():
    system = sc.Spacecraft()
    observers = {
        k: sc.observer(system, "md", "learned", substeps=n, dual=d)
        for k, (n, d) in VARIANTS.items()
    }
    table = Table(title="MD (learned): largest |estimate - primal at 16 sub-steps|, wall s")
    for col in ["run", *(f"{k}: fa (mN m) / fs (mrad) / s" for k in list(VARIANTS)[1:])]:
        table.add_column(col, justify="right")
    compiled = set()
    for label, kw in runs():
        name = kw.pop("name")
        out = {}
        for k, obs in observers.items():
            structure = (k, name, "faults" in kw)
            if structure not in compiled:  # compile once per program, outside the timing
                sc.run_scenario(name, observer=obs, save_every=10, **kw)
                compiled.add(structure)
            start = time.perf_counter()
            traj = sc.run_scenario(name, observer=obs, save_every=10, **kw).trajectory
            run = from_trajectory(system, obs, traj).raise_if_diverged()
            fa, fs = np.asarray(run.fa_hat), np.asarray(run.fs_hat)
            out[k] = (fa, fs, time.perf_counter() - start)
        fa0, fs0, _ = out["primal 16"]
        cells = [
            f"{1e3 * np.abs(fa - fa0).max():.2g} / {1e3 * np.abs(fs - fs0).max():.2g} / {w:.1f}"
            for k, (fa, fs, w) in out.items()
            if k != "primal 16"
        ]
        table.add_row(label, *cells)
        Console(width=170).print(f"{label}: " + " | ".join(cells))
    Console(width=170).print(table)


if __name__ == "__main__":
    main()
