"""The dual form of the adaptation law against the primal one (docs/adaptation.md).

The case study's MD observer (learned features) co-simulated on Scenarios A and B, without
noise and with noise of 1e-4 (seed 1), and on the 8 random tuning scenarios of seed 7 with
noise (the scenarios the observer's settings were chosen on), 60 s each. The primal and dual
forms are one ODE in two coordinates, so both converge to one exact flow as their steps
shrink; each at 16 steps per 1 ms sample is a reference, and their disagreement bounds how
close to the exact flow either is. Against each reference, the largest difference of the
actuator (mN m) and sensor (mrad) fault estimates of the primal law at its default 8
sub-steps and of the dual form at 1 and 2 steps, with the wall time of each compiled run.

Run: .venv/bin/python benchmarks/dual_form.py   (about 20 minutes on 2 cores)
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

REFERENCES = ("primal 16", "dual 16")
VARIANTS = {
    "primal 16": (16, False),
    "dual 16": (16, True),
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
    table = Table(title="MD (learned): largest |estimate - reference|: fa (mN m) / fs (mrad)")
    table.add_column("run")
    table.add_column("primal 16 - dual 16", justify="right")
    for k in list(VARIANTS)[2:]:
        for ref in REFERENCES:
            table.add_column(f"{k} - {ref}", justify="right")
        table.add_column(f"{k}: s", justify="right")
    compiled = set()
    for label, kw in runs():
        name = kw.pop("name")
        out = {}
        for k, obs in observers.items():
            if k not in compiled:  # one program per variant (every scenario is data)
                sc.run_scenario(name, observer=obs, save_every=10, **kw)
                compiled.add(k)
            start = time.perf_counter()
            traj = sc.run_scenario(name, observer=obs, save_every=10, **kw).trajectory
            run = from_trajectory(system, obs, traj).raise_if_diverged()
            fa, fs = np.asarray(run.fa_hat), np.asarray(run.fs_hat)
            out[k] = (fa, fs, time.perf_counter() - start)

        def gap(a, b):
            return (
                f"{1e3 * np.abs(out[a][0] - out[b][0]).max():.2g} / "
                f"{1e3 * np.abs(out[a][1] - out[b][1]).max():.2g}"
            )

        cells = [gap(*REFERENCES)]
        for k in list(VARIANTS)[2:]:
            cells += [gap(k, ref) for ref in REFERENCES] + [f"{out[k][2]:.1f}"]
        table.add_row(label, *cells)
        Console(width=200).print(f"{label}: " + " | ".join(cells))
    Console(width=240).print(table)


if __name__ == "__main__":
    main()
