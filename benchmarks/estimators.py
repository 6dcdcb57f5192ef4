"""Benchmark sections ``observer`` (the learned MD observer), ``ekf`` and ``ukf``: the
co-simulated Scenario-B closed loop with each estimator, one run, runs side by side in
`PARALLEL` threads (one compiled single run each at a time, as the campaign's workers and
the diagnosis's calibration run them), batches of 64 and 256 (one `vmap`), the batch of
256 in `PARALLEL` chunks on threads (`parallel_vmap`, compiled with its `BATCH_OPTIONS` and
with XLA's defaults), the achieved FLOP rate, and the
float64 matrix-multiply peak as the roofline.

FLOPs per closed-loop sample come from XLA's cost analysis of loop-free pieces: the plant's
RK4 step with the controller and one estimator step, with the observer's sub-steps counted
as its single sub-step times their number (XLA counts the body of a loop once, whatever its
trip count, so the compiled simulation's own analysis would undercount). The batched
throughput is then flops_per_sample * runs * samples / wall time.
"""

import time
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from rich.console import Console

from mirrorfdi._core.batching import vectorised_batches
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.casestudies.spacecraft import _reproduce as rep
from mirrorfdi.simulation import RK4, parallel_vmap, simulate

console = Console()
DT = 1e-3


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def scenario_b(roll_amplitude):
    """Scenario B with the roll sensor amplitude as a (batchable) array."""
    from mirrorfdi.systems import FaultScenario, sinusoid

    base = sc.scenario("B")
    roll = sinusoid(roll_amplitude, 0.6 * np.pi, 15.0, 50.0)
    return FaultScenario(base.effectiveness_loss, base.actuator_bias, (roll, *base.sensor[1:]))


def matmul_peak_gflops(n: int = 2048, repeats: int = 3) -> float:
    """float64 matrix multiply by NumPy (its BLAS, all cores): 2 n^3 / best time."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    a @ b
    best = min(_timed(lambda: a @ b) for _ in range(repeats))
    return 2 * n**3 / best / 1e9


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return float(cost["flops"])


def flops_per_sample(system, controller, estimator, batch: int) -> dict:
    """FLOPs of one closed-loop sample for ``batch`` runs: plant + controller, and estimator."""
    scenario = sc.scenario("B")
    x0 = sc.initial_state(system)
    t = jnp.asarray(20.0)
    y = system.output(x0, scenario.fs(t))
    u = controller(t, y)
    state = estimator.init(system, 0.0)
    xs = jnp.broadcast_to(x0, (batch, *x0.shape))
    states = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *a.shape)), state)

    def plant(x):
        y_ = system.output(x, scenario.fs(t))
        u_ = controller(t, y_)
        fa = system.actuator_fault_signal(u_, scenario.eta(t), scenario.bias(t))
        return RK4().step(lambda _t, x__: system.dynamics(x__, u_, fa), t, x, DT)

    substeps = int(getattr(estimator, "substeps", 1))

    def estimate(s):
        if substeps == 1:
            return estimator.step(system, s, t, y, u, DT)
        # one of the adaptive observer's sub-steps: RK4 on its joint vector field
        h = DT / substeps
        return RK4().step(lambda _t, s_: estimator.rates(system, s_, y, u), t, s, h)

    # the batch as `vmap` vectorises it: XLA counts a loop's body once, so the observer's
    # field looped over the runs (`looped_when_batched`) would count as one run's
    with vectorised_batches():
        plant_flops = _flops(jax.vmap(plant), xs)
        estimator_flops = substeps * _flops(jax.vmap(estimate), states)
    return {
        "plant_flops_per_sample": plant_flops / batch,
        "estimator_flops_per_sample": estimator_flops / batch,
        "flops_per_sample": (plant_flops + estimator_flops) / batch,
    }


#: Threads of `parallel_sim_s_per_s_per_run`: the 2 cores the benchmarks are stated for.
PARALLEL = 2

#: The primal adaptation law at 8 sub-steps per sample, the observer's default before the
#: dual form (section ``observer_primal``, beside ``observer``).
PRIMAL = {"dual": False, "substeps": 8}


def estimator_for(name: str, system):
    if name == "observer_primal":
        return rep.method_observer(system, "md", **PRIMAL)
    return rep.method_observer(system, {"observer": "md"}.get(name, name))


def bench_estimator(name: str, repeats: int, quick: bool, numpy_reference=None) -> dict:
    """One section: ``name`` in observer (learned MD), ekf, ukf."""
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    x0 = sc.initial_state(system)
    estimator = estimator_for(name, system)
    save_every = 100
    single_h, b64_h, b256_h = (2.0, 0.5, 0.2) if quick else (10.0, 2.0, 1.0)

    def run(amp, horizon):
        return simulate(
            system,
            controller,
            scenario_b(amp),
            x0,
            dt=DT,
            n_steps=round(horizon / DT),
            observer=estimator,
            save_every=save_every,
        )

    console.print(f"{name}: one run ...")
    start = time.perf_counter()
    jax.block_until_ready(run(0.035, single_h))
    first = time.perf_counter() - start
    single = best_of(lambda: run(0.035, single_h), repeats)
    # many runs as the library's executors run them: compiled single runs, one per core at
    # a time (JAX releases the interpreter lock while a compiled program runs)
    runs = [jnp.asarray(a) for a in np.linspace(0.5, 1.5, 4 * PARALLEL) * 0.035]
    parallel_h = single_h / 2
    jax.block_until_ready(run(runs[0], parallel_h))
    with ThreadPoolExecutor(PARALLEL) as pool:
        parallel = best_of(
            lambda: list(pool.map(lambda a: jax.block_until_ready(run(a, parallel_h)), runs)),
            max(1, repeats - 1),
        )
    batch = {}
    for size, horizon in ((64, b64_h), (256, b256_h)):
        console.print(f"{name}: batch of {size} ...")
        amps = jnp.linspace(0.5, 1.5, size) * 0.035
        fn = eqx.filter_jit(eqx.filter_vmap(lambda a, h=horizon: run(a, h)))
        jax.block_until_ready(fn(amps))
        batch[size] = best_of(lambda fn=fn, amps=amps: fn(amps), max(1, repeats - 1))
    console.print(f"{name}: batch of 256 in {PARALLEL} chunks on threads ...")
    amps = jnp.linspace(0.5, 1.5, 256) * 0.035
    on_cores = parallel_vmap(lambda a: run(a, b256_h), workers=PARALLEL)
    jax.block_until_ready(on_cores(amps))
    cores = best_of(lambda: on_cores(amps), max(1, repeats - 1))
    # the same chunks compiled with XLA's own options, beside parallel_vmap's
    xla_default = parallel_vmap(lambda a: run(a, b256_h), workers=PARALLEL, compiler_options={})
    jax.block_until_ready(xla_default(amps))
    cores_default = best_of(lambda: xla_default(amps), max(1, repeats - 1))
    flops = flops_per_sample(system, controller, estimator, 256)
    out = {
        "scenario": "B",
        "estimator": {
            "observer": "md, learned features, dual form",
            "observer_primal": "md, learned features, primal law",
        }.get(name, name),
        "observer_steps_per_sample": int(getattr(estimator, "substeps", 1)),
        "dt_s": DT,
        "single_sim_s_per_s": single_h / single,
        "batch64_sim_s_per_s_per_run": 64 * b64_h / batch[64],
        "batch256_sim_s_per_s_per_run": 256 * b256_h / batch[256],
        "batch256_cores_sim_s_per_s_per_run": 256 * b256_h / cores,
        "batch256_cores_xla_default_sim_s_per_s_per_run": 256 * b256_h / cores_default,
        "parallel_workers": PARALLEL,
        "parallel_sim_s_per_s_per_run": len(runs) * parallel_h / parallel,
        **flops,
        "gflops_batch256": flops["flops_per_sample"] * 256 * round(b256_h / DT) / batch[256] / 1e9,
        "gflops_batch256_cores": flops["flops_per_sample"] * 256 * round(b256_h / DT) / cores / 1e9,
        "gflops_single": flops["flops_per_sample"] * round(single_h / DT) / single / 1e9,
        "compile_s": first - single,
    }
    if numpy_reference is not None:
        console.print(f"{name}: NumPy per-step loop ...")
        numpy_h = 0.2 if quick else 1.0
        out["numpy_sim_s_per_s"] = numpy_h / best_of(
            lambda: numpy_reference(estimator, numpy_h), max(1, repeats - 1)
        )
        out["ratio_single_vs_numpy"] = out["single_sim_s_per_s"] / out["numpy_sim_s_per_s"]
    out["ratio_batch64_vs_single"] = out["batch64_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    out["ratio_parallel_vs_single"] = (
        out["parallel_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    )
    out["ratio_batch256_vs_single"] = (
        out["batch256_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    )
    out["ratio_batch256_cores_vs_single"] = (
        out["batch256_cores_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    )
    out["ratio_batch_options_vs_xla_default"] = cores_default / cores
    out["notes"] = (
        f"horizons: single {single_h} s, batch64 {b64_h} s, batch256 {b256_h} s (also as "
        f"{PARALLEL} chunks of {256 // PARALLEL} in threads, parallel_vmap, with its "
        f"BATCH_OPTIONS and with XLA's defaults), parallel "
        f"{len(runs)} runs of {parallel_h} s in {PARALLEL} threads"
        + (f", numpy {numpy_h} s" if numpy_reference is not None else "")
        + f"; record every {save_every}th sample; best of {repeats} (batches "
        f"{max(1, repeats - 1)}); FLOPs from XLA cost analysis of one sample"
    )
    return out


def bench_filterpy(repeats: int, quick: bool) -> dict:
    """filterpy's UKF beside ours on the same Scenario-B telemetry (noise 1e-4): wall time per
    simulated second and the estimates' agreement and accuracy."""
    import filterpy
    import filterpy_ukf

    from mirrorfdi.observers import observe_telemetry

    system = sc.Spacecraft()
    horizon = 2.0 if quick else 10.0
    traj = sc.run_scenario("B", horizon=horizon, noise_std=rep.NOISE_STD, seed=7).trajectory
    t, y, u = (np.asarray(a) for a in (traj.t, traj.y, traj.u_cmd))
    ukf = rep.method_observer(system, "ukf")
    settings = {k: np.asarray(v) for k, v in rep.KALMAN.items()}

    def ours():
        return observe_telemetry(system, ukf, t, y, u)

    jax.block_until_ready(ours().state.z)
    our_s = best_of(lambda: ours().state.z, repeats)
    mine = np.asarray(ours().state.z)
    console.print(f"filterpy UKF over {horizon:g} s (Python loop) ...")
    theirs, their_s = filterpy_ukf.run(t, y, u, x_hat0=np.asarray(ukf.x_hat0), **settings)
    eta, fs = np.asarray(traj.eta), np.asarray(traj.fs)
    late = t >= horizon / 2

    def rmse(a, b):
        return float(np.sqrt(np.mean((a - b) ** 2)))

    return {
        "filterpy_version": filterpy.__version__,
        "scenario": "B",
        "horizon_s": horizon,
        "noise_std": rep.NOISE_STD,
        "ours_sim_s_per_s": horizon / our_s,
        "filterpy_sim_s_per_s": horizon / their_s,
        "ratio_ours_vs_filterpy": their_s / our_s,
        "max_abs_difference_state": float(np.abs(mine[:, :6] - theirs[:, :6]).max()),
        "max_abs_difference_eta": float(np.abs(mine[:, 6:10] - theirs[:, 6:10]).max()),
        "max_abs_difference_fs": float(np.abs(mine[:, 10:] - theirs[:, 10:]).max()),
        "ours_eta_rmse_second_half": rmse(mine[late, 6:10], eta[late]),
        "filterpy_eta_rmse_second_half": rmse(theirs[late, 6:10], eta[late]),
        "ours_fs_rmse_second_half": rmse(mine[late, 10:], fs[late]),
        "filterpy_fs_rmse_second_half": rmse(theirs[late, 10:], fs[late]),
        "notes": "the same telemetry (1 kHz), settings and sigma points; ours: one compiled "
        f"scan (best of {repeats}, after compilation), filterpy: its Python loop, once",
    }
