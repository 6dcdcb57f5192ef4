"""How finely the observer must step on 100 Hz telemetry (docs/adaptation.md).

Telemetry at 100 Hz as `mirrorfdi simulate --telemetry-rate 100` writes it (every 10th
sample of the 1 kHz run, 60 s, noise 1e-4), observed offline by the learned MD observer in
the dual form, against the same at 32 RK4 steps per sample (0.3125 ms): the largest
difference of fa_hat and fs_hat as a share of the reference's own RMSE against the true
faults (what the integration adds, against what the estimator misses), or "diverged", and
the mean number of RK4 steps per sample (each 4 evaluations of the field).

Variants: fixed counts of 4 and 8 steps per sample (8 was `mirrorfdi diagnose`'s; 1 and 2
diverge on Scenario B), and counts that follow the sensor law's stiffness
(`AdaptiveObserver`'s ``step_share`` kappa, ``substeps`` the floor); by default those of
`QUICK`, with ``--all`` every one of `VARIANTS`. The choice is made on the tuning set: the
nominal run, Scenarios A and B (seed 5) and the 8 random tuning scenarios of seed 7 (those
the observer's settings were chosen on); the held-out set, 8 random scenarios of seed 11
(noise seed 13), is reported and not chosen on.

Run: .venv/bin/python benchmarks/telemetry_steps.py [--all]   (10 minutes on 2 cores; six of
the variants took 14)
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
from mirrorfdi import DivergenceError  # noqa: E402
from mirrorfdi.observers import observe_telemetry  # noqa: E402
from mirrorfdi.systems import sample_scenarios  # noqa: E402

VARIANTS = {
    "fixed 4": dict(substeps=4),
    "fixed 8": dict(substeps=8),
    "kappa 0.5, floor 1": dict(substeps=1, step_share=0.5),
    "kappa 1, floor 2": dict(substeps=2, step_share=1.0),
    "kappa 1, floor 3": dict(substeps=3, step_share=1.0),
    "kappa 1, floor 4": dict(substeps=4, step_share=1.0),
    "kappa 0.5, floor 2": dict(substeps=2, step_share=0.5),
    "kappa 0.25, floor 2": dict(substeps=2, step_share=0.25),
}
#: The variants to run (``--all``: every one; the others were measured once, see the docs).
QUICK = ("fixed 8", "kappa 1, floor 2", "kappa 1, floor 3", "kappa 1, floor 4")


def files():
    """(set, label, run_scenario keywords) of every telemetry file."""
    for name in ("nominal", "A", "B"):
        yield "tuning", name, dict(name=name, noise_std=1e-4, seed=5)
    for group, seed, noise_seed in (("tuning", 7, 3), ("held out", 11, 13)):
        drawn = sample_scenarios(seed, 8, 4, 3, sc.HORIZON, sc.fault_distribution())
        for i in range(8):
            faults = jax.tree.map(lambda a, i=i: a[i], drawn)
            kw = dict(name="nominal", faults=faults, noise_std=1e-4, seed=noise_seed)
            yield group, f"seed {seed} #{i}", kw


def steps_per_sample(system, observer, run, y) -> float:
    """The mean RK4 steps per sample that ``observer`` took along ``run`` (its own states
    stepped again, each sample alone, repeats included)."""
    dt = run.t[1] - run.t[0]

    def count(state, t, y_k, u_k):
        return observer.counted_step(system, state, t, y_k, u_k, dt)[1]

    return float(np.mean(jax.jit(jax.vmap(count))(run.state, run.t, jnp.asarray(y), run.u)))


def main():
    chosen = VARIANTS if "--all" in sys.argv[1:] else {k: VARIANTS[k] for k in QUICK}
    system = sc.Spacecraft()
    console = Console(width=200)
    observers = {k: sc.observer(system, "md", "learned", **kw) for k, kw in chosen.items()}
    reference = sc.observer(system, "md", "learned", substeps=32)
    # per set and variant: the worst share of the reference's own error, for fa and fs, and
    # the steps per sample of each file
    worst = {(g, k): [0.0, 0.0, []] for g in ("tuning", "held out") for k in chosen}
    table = Table(
        title="|estimate - 32-step reference|, largest, as % of the reference's RMSE against "
        "the true faults: fa / fs, and RK4 steps per sample"
    )
    table.add_column("file")
    table.add_column("reference RMSE fa (mN m) / fs (mrad)", justify="right")
    for k in chosen:
        table.add_column(k, justify="right")
    for group, label, kw in files():
        traj = sc.run_scenario(**kw).trajectory
        t, y, u, fa, fs = (
            np.asarray(a)[::10] for a in (traj.t, traj.y, traj.u_cmd, traj.fa, traj.fs)
        )
        ref = observe_telemetry(system, reference, t, y, u)
        rmse_a = np.sqrt(np.mean((np.asarray(ref.fa_hat) - fa) ** 2))
        rmse_s = np.sqrt(np.mean((np.asarray(ref.fs_hat) - fs) ** 2))
        cells = [f"{1e3 * rmse_a:.3g} / {1e3 * rmse_s:.3g}"]
        for k, obs in observers.items():
            try:
                run = observe_telemetry(system, obs, t, y, u).raise_if_diverged()
            except DivergenceError:
                cells.append("diverged")
                worst[group, k][:2] = [np.inf, np.inf]
                continue
            da = np.abs(np.asarray(run.fa_hat) - np.asarray(ref.fa_hat)).max() / rmse_a
            ds = np.abs(np.asarray(run.fs_hat) - np.asarray(ref.fs_hat)).max() / rmse_s
            n = steps_per_sample(system, obs, run, y)
            w = worst[group, k]
            w[0], w[1] = max(w[0], da), max(w[1], ds)
            w[2].append(n)
            cells.append(f"{100 * da:.2g} / {100 * ds:.2g}, {n:.2f}")
        table.add_row(f"{group}: {label}", *cells)
        console.print(f"{group}: {label}: " + " | ".join(cells))
    for group in ("tuning", "held out"):
        cells = [""]
        for k in chosen:
            da, ds, n = worst[group, k]
            mean = f"{np.mean(n):.2f}" if n else "-"
            cells.append(f"{100 * da:.2g} / {100 * ds:.2g}, {mean}")
        table.add_row(f"{group}: worst, mean steps", *cells)
    console.print(table)


if __name__ == "__main__":
    main()
