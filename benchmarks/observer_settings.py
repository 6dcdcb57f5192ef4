"""The measurements behind the case-study observer's defaults (docs/observers.md).

For each scenario, law and normalisation (raw at the default gamma_a, c = 1 at gamma_a
10), and three feature scales, the co-simulated observer's accuracy: mean |eta_hat - eta|
over the fault windows of wheels 2 and 3 and over the healthy wheels (10-55 s), the
sensor-fault RMSE over the roll and pitch windows, the peak yaw (healthy) sensor estimate
after 10 s, and the attitude-estimate RMSE after 5 s.
Run: .venv/bin/python benchmarks/observer_settings.py
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
from mirrorfdi.decisions import effectiveness  # noqa: E402
from mirrorfdi.observers import (  # noqa: E402
    AdaptiveObserver,
    InputAndBias,
    Rescaled,
    from_trajectory,
)

#: Each law at its own actuator gain: the raw law's default, and the normalised law's best
#: on the tuning scenarios (docs/observers.md).
GAMMA_A = {None: sc.OBSERVER_DEFAULTS["gamma_a"], 1.0: 10.0}


def measure(name, law, normalisation, input_scale):
    system = sc.Spacecraft()
    observer = sc.observer(system, law, normalisation=normalisation, gamma_a=GAMMA_A[normalisation])
    if input_scale != sc.INPUT_SCALE:
        fields = {f: getattr(observer, f) for f in AdaptiveObserver.__dataclass_fields__}
        phi = InputAndBias(4, input_scale=input_scale)
        scale = getattr(observer.actuator_features, "scale", None)  # the bias feature's
        fields["actuator_features"] = phi if scale is None else Rescaled(phi, scale)
        observer = AdaptiveObserver(**fields)
    traj = sc.run_scenario(name, observer=observer, save_every=10).trajectory
    run = from_trajectory(system, observer, traj).raise_if_diverged()
    t = np.asarray(traj.t)
    eta, eta_hat = np.asarray(traj.eta), effectiveness(t, run.u, run.fa_hat, window=4.0)
    fs, fs_hat = np.asarray(traj.fs), np.asarray(run.fs_hat)

    def between(a, b):
        return (t >= a) & (t <= b)

    err = np.abs(eta_hat - eta)
    attitude = np.asarray(run.x_hat - traj.x)[t > 5, :3]
    return {
        "eta w2": err[between(20, 50), 1].mean(),
        "eta w3": err[between(10, 35), 2].mean(),
        "eta healthy": err[between(10, 55)][:, [0, 3]].mean(),
        "fs roll (mrad)": 1e3 * np.sqrt(((fs_hat - fs)[between(15, 50), 0] ** 2).mean()),
        "fs pitch (mrad)": 1e3 * np.sqrt(((fs_hat - fs)[between(20, 55), 1] ** 2).mean()),
        "yaw peak (mrad)": 1e3 * np.abs(fs_hat[t > 10, 2]).max(),
        "attitude (mrad)": 1e3 * np.sqrt((attitude**2).mean()),
    }


def main():
    table = Table(title="case-study observer, co-simulated (eta: mean abs error)")
    columns = None
    for input_scale in (sc.INPUT_SCALE, 0.1 * sc.INPUT_SCALE, 10 * sc.INPUT_SCALE):
        for name in ("A", "B"):
            for law in ("md", "gd"):
                for c in (None, 1.0):
                    m = measure(name, law, c, input_scale)
                    if columns is None:
                        columns = list(m)
                        for col in ["u_s (N m)", "scen.", "law", "c", *columns]:
                            table.add_column(col, justify="right")
                    table.add_row(
                        f"{input_scale:g}",
                        name,
                        law,
                        "raw" if c is None else f"{c:g}",
                        *(f"{m[k]:.3f}" for k in columns),
                    )
    Console(width=160).print(table)


if __name__ == "__main__":
    main()
