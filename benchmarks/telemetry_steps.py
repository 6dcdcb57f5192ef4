"""How finely the observer must step on 100 Hz telemetry (docs/adaptation.md).

Scenario B and the nominal run, 60 s, noise 1e-4, recorded at 100 Hz as `mirrorfdi simulate
--telemetry-rate 100` writes it (every 10th sample of the 1 kHz run), observed offline by the
learned MD observer with RK4 steps of 10, 5, 2.5 and 1.25 ms (1, 2, 4 and 8 per sample) in
the dual form and at 1.25 ms in the primal law (what `mirrorfdi diagnose` runs), against the
dual form at 0.3125 ms (32 per sample): the largest difference of fa_hat (mN m) and fs_hat
(mrad), or "diverged".

Run: .venv/bin/python benchmarks/telemetry_steps.py   (about 3 minutes on 2 cores)
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
from mirrorfdi import DivergenceError  # noqa: E402
from mirrorfdi.observers import observe_telemetry  # noqa: E402

VARIANTS = {
    "dual, 10 ms": (True, 1),
    "dual, 5 ms": (True, 2),
    "dual, 2.5 ms": (True, 4),
    "dual, 1.25 ms": (True, 8),
    "primal, 1.25 ms": (False, 8),
}


def main():
    system = sc.Spacecraft()
    console = Console(width=160)
    for name in ("nominal", "B"):
        traj = sc.run_scenario(name, noise_std=1e-4, seed=5).trajectory
        t, y, u = (np.asarray(a)[::10] for a in (traj.t, traj.y, traj.u_cmd))

        def observe(dual, per_sample):
            obs = sc.observer(system, "md", "learned", dual=dual, substeps=1)
            return observe_telemetry(system, obs, t, y, u, substeps=per_sample)

        ref = observe(True, 32)
        cells = []
        for label, (dual, per_sample) in VARIANTS.items():
            try:
                run = observe(dual, per_sample).raise_if_diverged()
            except DivergenceError:
                cells.append(f"{label}: diverged")
                continue
            fa, fs = np.asarray(run.fa_hat), np.asarray(run.fs_hat)
            da = 1e3 * np.abs(fa - np.asarray(ref.fa_hat)).max()
            ds = 1e3 * np.abs(fs - np.asarray(ref.fs_hat)).max()
            cells.append(f"{label}: {da:.2g} / {ds:.2g}")
        console.print(f"{name}: " + " | ".join(cells))


if __name__ == "__main__":
    main()
