"""Benchmark section ``compile``: compile time per structurally different run.

The learned MD observer (what `mirrorfdi reproduce` runs) co-simulated with noise on the
nominal scenario, then A, B and one randomly drawn scenario, each called once in a fresh
process's jit cache: a call's wall time minus the same run's compiled wall time is its
compilation. Measured twice in one process: ``before``, with each scenario passed as written
(healthy channels ``None``, so each scenario is its own pytree and its own program, as the
simulator did before `FaultScenario.uniform`), and ``after``, with the simulator's uniform
form (one program for all four). Each mode uses its own number of steps, so neither reuses
the other's programs. ``traces_*`` counts the simulator's traces in each mode.
"""

import contextlib
import time
from unittest import mock

import jax
from estimators import DT, best_of
from rich.console import Console

from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.casestudies.spacecraft import _reproduce as rep
from mirrorfdi.simulation import _simulate as simulate_module
from mirrorfdi.simulation import simulate
from mirrorfdi.systems import FaultScenario, sample_scenarios

console = Console()


def bench_compile(repeats: int, quick: bool) -> dict:
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    x0 = sc.initial_state(system)
    estimator = rep.method_observer(system, "md")
    noise = sc.measurement_noise(rep.NOISE_STD, rep.NOISE_STD)
    drawn = sample_scenarios(0, 1, 4, 3, sc.HORIZON, sc.fault_distribution())
    scenarios = {
        "nominal": sc.scenario("nominal"),
        "A": sc.scenario("A"),
        "B": sc.scenario("B"),
        "drawn": jax.tree.map(lambda a: a[0], drawn),
    }
    horizon = 0.5 if quick else 2.0

    def run(scenario, n_steps):
        return simulate(
            system,
            controller,
            scenario,
            x0,
            dt=DT,
            n_steps=n_steps,
            noise=noise,
            key=jax.random.key(0),
            observer=estimator,
            save_every=100,
        ).x

    out = {"estimator": "md, learned features", "horizon_s": horizon}
    for extra, mode in enumerate(("before", "after")):
        n_steps = round(horizon / DT) + 100 * extra
        console.print(f"compile: {mode} ...")
        patch = (
            mock.patch.object(FaultScenario, "uniform", lambda self: self)
            if mode == "before"
            else contextlib.nullcontext()
        )
        with patch:
            traces = simulate_module._TRACE_COUNT
            first = {}
            for name, scenario in scenarios.items():
                start = time.perf_counter()
                jax.block_until_ready(run(scenario, n_steps))
                first[name] = time.perf_counter() - start
            traces = simulate_module._TRACE_COUNT - traces
            run_s = {
                name: best_of(lambda s=scenario: run(s, n_steps), repeats)
                for name, scenario in scenarios.items()
            }
        out[f"compile_s_{mode}"] = {k: max(first[k] - run_s[k], 0.0) for k in scenarios}
        out[f"traces_{mode}"] = traces
        out[f"run_s_{mode}"] = run_s
    after = out["compile_s_after"]
    out["second_scenario_compile_s"] = max(after[k] for k in ("A", "B", "drawn"))
    out["first_scenario_compile_s"] = after["nominal"]
    out["notes"] = (
        f"{horizon} s runs, noise {rep.NOISE_STD}; compile = first call - best of {repeats} "
        "compiled calls of the same run; before: each scenario as written (its own pytree), "
        "after: the simulator's uniform form; second_scenario_compile_s: the largest of A, B "
        "and the drawn one after nominal, with the uniform form"
    )
    return out
