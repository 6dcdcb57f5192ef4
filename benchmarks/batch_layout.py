"""How a batch lays out the learned MD observer's matrix products (docs/benchmarks.md).

Compiles the observer's vector field vmapped over 256 states of a Scenario-B run and lists
the matrix products of the compiled program (its HLO): each with its result's shape, and
whether it is one product over all runs (the runs a free dimension, the other operand shared)
or a batch of per-run products (``lhs_batch_dims``, each run's own matrix). Also counts the
fused kernels and loops. No timing: the layout alone.

Run: .venv/bin/python benchmarks/batch_layout.py   (about 10 seconds on 2 cores)
"""

import collections
import re

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402

RUNS = 256
DOT = re.compile(r"= f64\[([\d,]*)\]\S* dot\([^)]*\)([^\n]*)")


def main():
    system = sc.Spacecraft()
    obs = sc.observer(system, "md", "learned")
    traj = sc.run_scenario("B", observer=obs, horizon=2.0, save_every=1000).trajectory
    state = jax.tree.map(lambda a: a[-1], traj.observer)

    def batch(a):
        return jnp.broadcast_to(a, (RUNS, *jnp.shape(a)))

    args = (jax.tree.map(batch, state), batch(traj.y[-1]), batch(traj.u_cmd[-1]))
    field = jax.vmap(lambda s, y, u: obs.rates(system, s, y, u))
    hlo = jax.jit(field).lower(*args).compile().as_text()
    kinds = collections.Counter(
        (shape, "per run" if "batch_dims" in rest else "one over all runs")
        for shape, rest in DOT.findall(hlo)
    )
    table = Table(title=f"matrix products of the vector field, a batch of {RUNS}")
    for col in ("result shape", "kind", "count"):
        table.add_column(col)
    for (shape, kind), count in sorted(kinds.items()):
        table.add_row(f"[{shape}]", kind, str(count))
    console = Console()
    console.print(table)
    console.print(
        f"{sum(kinds.values())} products, {hlo.count(' fusion(')} fused kernels, "
        f"{hlo.count(' while(')} loops"
    )


if __name__ == "__main__":
    main()
