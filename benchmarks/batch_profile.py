"""What one evaluation of the learned MD observer's vector field costs per run, alone and
vmapped over batches of runs (docs/benchmarks.md): the whole field, and its pieces (both
feature networks, the mirror maps' inverse gradients, the actuator fault map G_f, the
dynamics), each chained in one compiled `lax.scan` as in `observer_profile.py`. The states
are those of a 60 s Scenario-B run, 256 samples of it, so that the batch holds weights of
every size the run goes through. Microseconds per run and call, best of 3.

Run: .venv/bin/python benchmarks/batch_profile.py   (about 3 minutes on 2 cores)
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
import observer_profile  # noqa: E402

BATCHES = (1, 8, 64, 256)
CALLS = {1: 5000, 8: 2000, 64: 500, 256: 200}


def main():
    system = sc.Spacecraft()
    obs = sc.observer(system, "md", "learned")
    traj = sc.run_scenario("B", observer=obs, horizon=60.0, save_every=200).trajectory
    pick = slice(44, 300)  # 256 samples from 8.8 s on: warm-up over, faults starting
    states = jax.tree.map(lambda a: a[pick], traj.observer)
    ys, us = traj.y[pick], traj.u_cmd[pick]

    def pieces(s, y, u):
        def nudge(a, b):
            return jax.tree.map(lambda p, q: p + 1e-12 * q, a, b)

        def vm(f, *args):
            return jax.vmap(f)(*args)

        return {
            "vector field (one RK4 stage)": (
                lambda c: nudge(c, vm(lambda c_, y_, u_: obs.rates(system, c_, y_, u_), c, y, u)),
                s,
            ),
            "both feature networks": (
                lambda x: x
                + 1e-12
                * (
                    jnp.sum(vm(obs.actuator_features, x, u))
                    + jnp.sum(vm(obs.sensor_features, x, u))
                ),
                s.x_hat,
            ),
            "inverse gradients (Newton)": (
                lambda c: (
                    c[0] + 1e-12 * vm(obs.actuator_map.grad_conjugate, c[0]),
                    c[1] + 1e-12 * vm(obs.sensor_map.grad_conjugate, c[1]),
                ),
                (s.wa, s.ws),
            ),
            "actuator fault map G_f": (
                lambda x: x + 1e-12 * jnp.sum(vm(system.actuator_fault_map, x)),
                s.x_hat,
            ),
            "dynamics f + g u + G_f fa": (
                lambda x: x + 1e-12 * vm(system.dynamics, x, u, u),
                s.x_hat,
            ),
        }

    rows = {}
    for batch in BATCHES:
        observer_profile.N = CALLS[batch]
        s, y, u = jax.tree.map(lambda a: a[:batch], (states, ys, us))
        for name, (fn, carry) in pieces(s, y, u).items():
            us_per_run = observer_profile.per_call_us(fn, carry) / batch
            rows.setdefault(name, {})[batch] = us_per_run
            Console().print(f"batch {batch}: {name}: {us_per_run:.3f} us per run")
    table = Table(title="us per run and call, best of 3 (vmapped over the batch)")
    table.add_column("piece")
    for batch in BATCHES:
        table.add_column(f"{batch}", justify="right")
    for name, by_batch in rows.items():
        table.add_row(name, *(f"{by_batch[b]:.2f}" for b in BATCHES))
    Console(width=120).print(table)


if __name__ == "__main__":
    main()
