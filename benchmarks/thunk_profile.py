"""Where XLA's CPU runtime spends one estimator step (docs/benchmarks.md, "XLA's profile").

Each estimator step is chained ``S`` times in one compiled `lax.scan` on a Scenario-B state
(as in `observer_profile.py`), one run and `vmap`-ped batches of 64: the learned MD
observer's RK4 step (the dual form, one of the case study's 2 steps per sample) and the
augmented UKF's step. For each, the wall and the process CPU time per run and step, then
one chain under `jax.profiler.trace`: every thunk XLA's runtime executed, timed by the
profiler, grouped by kind (loops, matrix products, LAPACK calls, the other fused kernels)
and listed by total time. A loop's time includes its body's thunks; those are not counted
again in the other kinds (unless the runtime ran them on the other core, where they are
seen outside the loop's span). The profiler adds a fixed cost to every thunk it times, so the
shares, not the absolute times, are what this measures.

Without options the programs are compiled as XLA does by default, kernel by kernel. With
``--whole-loops`` they are compiled as the command line compiles them
(`mirrorfdi.enable_single_kernel_loops`): a single run's chain is then one kernel with
nothing inside to profile (its wall and CPU time are still reported), while a batch, whose
loop holds library kernels, stays kernel by kernel, with loops free of them inside (the
elastic net's Newton iterations) compiled as one kernel each. That mode also profiles the
EKF and batches of 256, the size of the benchmark's largest batch.

Run: .venv/bin/python benchmarks/thunk_profile.py [--whole-loops]   (about 2 minutes on 2
cores; 3 with the option)
"""

import collections
import gzip
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import jax

import mirrorfdi

WHOLE_LOOPS = "--whole-loops" in sys.argv[1:]

jax.config.update("jax_enable_x64", True)
if WHOLE_LOOPS:
    mirrorfdi.enable_single_kernel_loops()  # before JAX's backend starts

import jax.numpy as jnp  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import mirrorfdi.casestudies.spacecraft as sc  # noqa: E402
from mirrorfdi.casestudies.spacecraft import _reproduce as rep  # noqa: E402
from mirrorfdi.simulation import RK4  # noqa: E402

console = Console(width=120)
KINDS = (
    ("loops (while, with their bodies)", r"^while"),
    ("loops compiled as one kernel (small calls)", r"^call"),
    ("matrix products (dot, YNNPACK)", r"^(dot|ynn_fusion|dot_general)"),
    ("LAPACK (Cholesky, triangular solves)", r"^(cholesky|triangular_solve|custom-call)"),
    ("other fused kernels", r"fusion|^(copy|slice|concatenate|pad|bitcast)"),
)


#: XLA's names of thunks (fusion.3, while.12, dot.4, ...), not the host's trace events
THUNK_NAME = re.compile(r"^[a-z][\w\-]*(\.\d+)?$")


def _kind(name: str) -> str:
    for kind, pattern in KINDS:
        if re.search(pattern, name):
            return kind
    return "other thunks"


def _exclusive_outside_loops(events):
    """The thunk events that are not inside a loop's event (same thread, within its span),
    and the loops themselves: each thunk is counted once."""
    kept = []
    by_thread = collections.defaultdict(list)
    for e in events:
        by_thread[e["tid"]].append(e)
    for evs in by_thread.values():
        evs.sort(key=lambda e: (e["ts"], -e["dur"]))
        loop_end = -1.0
        for e in evs:
            if e["ts"] < loop_end:
                continue  # inside a loop counted whole
            kept.append(e)
            if e["name"].startswith("while"):
                loop_end = e["ts"] + e["dur"]
    return kept


def _chain(step, steps):
    return jax.jit(lambda c: jax.lax.scan(lambda c_, _: (step(c_), None), c, None, length=steps)[0])


def profile(name: str, step, carry, runs: int, steps: int, traced_steps: int) -> dict:
    """Time ``steps`` chained calls of ``step`` on ``carry``, then trace a chain of
    ``traced_steps`` (short: the profiler keeps a bounded number of events)."""
    loop, short = _chain(step, steps), _chain(step, traced_steps)
    jax.block_until_ready(loop(carry))
    jax.block_until_ready(short(carry))
    wall = cpu = float("inf")
    for _ in range(3):
        w0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(loop(carry))
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            jax.block_until_ready(short(carry))
        trace = next(Path(tmp).rglob("*.trace.json.gz"))
        events = json.load(gzip.open(trace))["traceEvents"]
    thunks = [
        e
        for e in events
        if e.get("ph") == "X" and THUNK_NAME.match(e["name"]) and e.get("dur", 0) > 0
    ]
    us = 1e6 / (runs * steps)
    loops = [e for e in thunks if e["name"].startswith("while")]
    if not loops:  # the chain compiled as one kernel (--whole-loops): no thunks inside
        console.print(
            f"[bold]{name}[/]: {wall * us:.2f} us wall, {cpu * us:.2f} us CPU per run and step "
            f"(CPU / wall {cpu / wall:.2f}); the chain is one kernel, nothing inside to profile"
        )
        return {"wall_us": wall * us, "cpu_us": cpu * us, "shares": {}}
    # the chain's own scan is the longest loop: everything else runs inside it
    chain = max(loops, key=lambda e: e["dur"])
    thunks = [e for e in thunks if e is not chain]
    kept = _exclusive_outside_loops(thunks)
    total = sum(e["dur"] for e in kept)
    by_kind, by_name, calls = collections.Counter(), collections.Counter(), collections.Counter()
    for e in kept:
        by_kind[_kind(e["name"])] += e["dur"]
        by_name[e["name"]] += e["dur"]
        calls[e["name"]] += 1
    console.print(
        f"[bold]{name}[/]: {wall * us:.2f} us wall, {cpu * us:.2f} us CPU per run and step "
        f"(CPU / wall {cpu / wall:.2f}); {len(kept) / traced_steps:.0f} thunks per step outside "
        "loops"
    )
    table = Table(title=f"{name}: thunk time by kind (profiled)")
    table.add_column("kind")
    table.add_column("share", justify="right")
    for kind, dur in by_kind.most_common():
        table.add_row(kind, f"{100 * dur / total:.0f} %")
    console.print(table)
    top = Table(title=f"{name}: the 8 costliest thunks")
    for col in ("thunk", "share", "calls per step"):
        top.add_column(col, justify="left" if col == "thunk" else "right")
    for thunk, dur in by_name.most_common(8):
        top.add_row(thunk, f"{100 * dur / total:.1f} %", f"{calls[thunk] / traced_steps:.1f}")
    console.print(top)
    return {
        "wall_us": wall * us,
        "cpu_us": cpu * us,
        "shares": {k: v / total for k, v in by_kind.items()},
    }


def main():
    system = sc.Spacecraft()
    observer = sc.observer(system, "md", "learned")
    run = sc.run_scenario("B", observer=observer, horizon=30.0, save_every=1000)
    k = -1  # 30 s: faults active, weights grown
    state = jax.tree.map(lambda a: a[k], run.trajectory.observer)
    y, u, t = run.trajectory.y[k], run.trajectory.u_cmd[k], jnp.asarray(30.0)
    h = 0.5e-3  # one of the 2 RK4 steps of a 1 ms sample

    def observer_step(s):
        return RK4().step(lambda _t, z: observer.rates(system, z, y, u, 1.0), t, s, h)

    ukf = rep.method_observer(system, "ukf")
    ukf_state = ukf.init(system, 0.0)

    def ukf_step(s):
        return ukf.step(system, s, t, y, u, 1e-3)

    def batch(s, n):  # n slightly different copies: no lane is a duplicate XLA could share
        spread = 1.0 + 1e-6 * jnp.arange(n)
        return jax.tree.map(lambda a: a * spread.reshape((n,) + (1,) * a.ndim), s)

    profile("observer RK4 step, one run", observer_step, state, 1, 5000, 200)
    observers = jax.vmap(observer_step)
    profile("observer RK4 step, batch of 64", observers, batch(state, 64), 64, 200, 20)
    if WHOLE_LOOPS:
        profile("observer RK4 step, batch of 256", observers, batch(state, 256), 256, 60, 6)
        ekf = rep.method_observer(system, "ekf")

        def ekf_step(s):
            return ekf.step(system, s, t, y, u, 1e-3)

        ekf_state = ekf.init(system, 0.0)
        profile("EKF step, one run", ekf_step, ekf_state, 1, 2000, 200)
        profile("EKF step, batch of 256", jax.vmap(ekf_step), batch(ekf_state, 256), 256, 40, 5)
    profile("UKF step, one run", ukf_step, ukf_state, 1, 2000, 200)
    profile("UKF step, batch of 64", jax.vmap(ukf_step), batch(ukf_state, 64), 64, 100, 20)
    if WHOLE_LOOPS:
        profile("UKF step, batch of 256", jax.vmap(ukf_step), batch(ukf_state, 256), 256, 40, 5)


if __name__ == "__main__":
    main()
