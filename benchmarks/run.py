"""`make bench`: throughput of the closed-loop simulator, into benchmarks/latest.json.

Measured side by side in one process on the same machine: the plain NumPy per-step loop of
numpy_spacecraft.py, the JAX simulator on one run, and `vmap`-ped batches of 64 and 256 runs
of scenario B; the same with the adaptive observer co-simulated (section ``observer``,
against the plain NumPy observer of numpy_observer.py); the isolability Jacobians against
SymPy. Each timing is the best of ``--repeats`` runs after compilation (the machine is shared;
the minimum is the least disturbed). ``--only SECTION`` (repeatable) runs some sections; the
other benchmark sections already in the file are kept. XLA compiles loops as the command line
does (`mirrorfdi.enable_single_kernel_loops`), unless ``XLA_FLAGS`` already sets
``xla_cpu_small_while_loop_byte_threshold`` (1024 is XLA's default: loops kernel by kernel).
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax

import mirrorfdi

jax.config.update("jax_enable_x64", True)
mirrorfdi.enable_single_kernel_loops()  # before JAX's backend starts

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import estimators  # noqa: E402
import numpy_observer  # noqa: E402
import numpy_spacecraft  # noqa: E402
from campaign_executors import bench_campaign  # noqa: E402
from compilation import bench_compile  # noqa: E402
from diagnose_wall import bench_diagnose  # noqa: E402
from estimators import PARALLEL, best_of, scenario_b  # noqa: E402

from mirrorfdi.casestudies import spacecraft as sc  # noqa: E402
from mirrorfdi.simulation import parallel_vmap, simulate  # noqa: E402

console = Console()


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "mirrorfdi": mirrorfdi.__version__,
        "commit": source_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def source_commit() -> str | None:
    """The git commit of the code measured, with ``-dirty`` when it has uncommitted changes;
    None outside a git checkout (an installed package)."""
    root = Path(__file__).resolve().parent.parent

    def git(*args):
        try:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
        except OSError:  # no git on this machine
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return None
    return commit + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def bench_simulate(repeats: int, quick: bool) -> dict:
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    x0 = sc.initial_state(system)
    dt = 1e-3
    single_horizon, batch_horizon, save_every = (10.0, 2.0, 100) if quick else (60.0, 10.0, 100)

    console.print("NumPy per-step loop ...")
    numpy_horizon = 2.0 if quick else 10.0
    numpy_s = best_of(lambda: numpy_spacecraft.simulate(numpy_horizon, dt), max(1, repeats - 1))

    def run(amp, horizon, every):
        return simulate(
            system,
            controller,
            scenario_b(amp),
            x0,
            dt=dt,
            n_steps=round(horizon / dt),
            save_every=every,
        )

    console.print("JAX single run ...")
    start = time.perf_counter()
    jax.block_until_ready(run(0.035, single_horizon, save_every))
    first_s = time.perf_counter() - start
    single_s = best_of(lambda: run(0.035, single_horizon, save_every), repeats)
    compile_s = first_s - single_s  # the first call compiles, then runs once
    jax.block_until_ready(run(0.035, single_horizon, 1))
    single_full_s = best_of(lambda: run(0.035, single_horizon, 1), repeats)

    batch = {}
    for size in (64, 256):
        console.print(f"JAX batch of {size} ...")
        amps = jnp.linspace(0.5, 1.5, size) * 0.035
        fn = eqx.filter_jit(eqx.filter_vmap(lambda a: run(a, batch_horizon, save_every)))
        jax.block_until_ready(fn(amps))
        batch[size] = best_of(lambda: fn(amps), repeats)
    console.print("JAX batch of 256 in chunks on threads ...")
    on_cores = parallel_vmap(lambda a: run(a, batch_horizon, save_every), workers=PARALLEL)
    jax.block_until_ready(on_cores(amps))
    cores_s = best_of(lambda: on_cores(amps), repeats)

    out = {
        "scenario": "B",
        "dt_s": dt,
        "numpy_sim_s_per_s": numpy_horizon / numpy_s,
        "single_sim_s_per_s": single_horizon / single_s,
        "single_every_sample_sim_s_per_s": single_horizon / single_full_s,
        "batch64_sim_s_per_s_per_run": 64 * batch_horizon / batch[64],
        "batch256_sim_s_per_s_per_run": 256 * batch_horizon / batch[256],
        "batch256_cores_sim_s_per_s_per_run": 256 * batch_horizon / cores_s,
        "parallel_workers": PARALLEL,
        "compile_s": compile_s,
        "notes": (
            f"single and batch runs record every {save_every}th sample "
            "(single_every_sample_* records all of them, as `mirrorfdi simulate` does); "
            f"horizons: numpy {numpy_horizon} s, single {single_horizon} s, batch "
            f"{batch_horizon} s (the batch of 256 also as {PARALLEL} chunks in threads, "
            f"parallel_vmap); best of {repeats}"
        ),
    }
    out["ratio_single_vs_numpy"] = out["single_sim_s_per_s"] / out["numpy_sim_s_per_s"]
    out["ratio_batch64_vs_single"] = out["batch64_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    out["ratio_batch256_vs_single"] = (
        out["batch256_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    )
    out["ratio_batch256_cores_vs_single"] = (
        out["batch256_cores_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    )
    return out


def bench_observer_learned(repeats: int, quick: bool) -> dict:
    """The learned MD observer (what `mirrorfdi reproduce` runs) with the common keys, beside
    the NumPy observer of numpy_observer.py with the same learned features."""

    def numpy_reference(estimator, horizon):
        obs = numpy_observer.NumpyObserver(estimator)
        return numpy_observer.simulate(obs, horizon, 1e-3)[3]

    return estimators.bench_estimator("observer", repeats, quick, numpy_reference)


def bench_observer(repeats: int, quick: bool) -> dict:
    """Scenario B with the fixed-feature observer (`sc.observer(system, "md")`, elastic-net
    mirror descent) stepped every sample: the NumPy loop with numpy_observer.py, one JAX run
    and a vmapped batch of 64 (roll sensor amplitude 0.5x to 1.5x), each also without the
    observer, so its marginal cost per step shows."""
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    x0 = sc.initial_state(system)
    dt = 1e-3
    save_every = 100
    numpy_horizon, single_horizon, batch_horizon = (1.0, 10.0, 2.0) if quick else (5.0, 60.0, 10.0)
    batch_size = 64
    console.print("observer: contraction design (LMI) ...")
    obs = sc.observer(system, "md")

    console.print("observer: NumPy per-step loop, with and without the observer ...")
    numpy_obs = numpy_observer.NumpyObserver(obs)  # parameters converted to NumPy once
    numpy_repeats = max(1, repeats - 1)
    numpy_s = best_of(
        lambda: numpy_observer.simulate(numpy_obs, numpy_horizon, dt)[3], numpy_repeats
    )
    numpy_plain_s = best_of(lambda: numpy_spacecraft.simulate(numpy_horizon, dt)[1], numpy_repeats)

    def run(amp, horizon, with_observer):
        return simulate(
            system,
            controller,
            scenario_b(amp),
            x0,
            dt=dt,
            n_steps=round(horizon / dt),
            observer=obs if with_observer else None,
            save_every=save_every,
        )

    console.print("observer: JAX single run, with and without the observer ...")
    start = time.perf_counter()
    jax.block_until_ready(run(0.035, single_horizon, True))
    first_s = time.perf_counter() - start
    single_s = best_of(lambda: run(0.035, single_horizon, True), repeats)
    compile_s = first_s - single_s
    jax.block_until_ready(run(0.035, single_horizon, False))
    single_plain_s = best_of(lambda: run(0.035, single_horizon, False), repeats)

    console.print(f"observer: JAX batch of {batch_size}, with and without the observer ...")
    amps = jnp.linspace(0.5, 1.5, batch_size) * 0.035
    batch = {}
    for with_observer in (True, False):
        fn = eqx.filter_jit(eqx.filter_vmap(lambda a, w=with_observer: run(a, batch_horizon, w)))
        jax.block_until_ready(fn(amps))
        batch[with_observer] = best_of(lambda fn=fn: fn(amps), repeats)

    def marginal_us(with_s, without_s, horizon, runs=1):
        return 1e6 * (with_s - without_s) / (runs * round(horizon / dt))

    out = {
        "scenario": "B",
        "law": "md",
        "dt_s": dt,
        "observer_substeps": int(getattr(obs, "substeps", 1)),  # RK4 steps per sample
        "numpy_sim_s_per_s": numpy_horizon / numpy_s,
        "numpy_observer_steps_per_s": round(numpy_horizon / dt) / numpy_s,
        "numpy_no_observer_sim_s_per_s": numpy_horizon / numpy_plain_s,
        "numpy_observer_marginal_us_per_step": marginal_us(numpy_s, numpy_plain_s, numpy_horizon),
        "single_sim_s_per_s": single_horizon / single_s,
        "single_observer_steps_per_s": round(single_horizon / dt) / single_s,
        "single_no_observer_sim_s_per_s": single_horizon / single_plain_s,
        "single_observer_marginal_us_per_step": marginal_us(
            single_s, single_plain_s, single_horizon
        ),
        "batch64_sim_s_per_s_per_run": batch_size * batch_horizon / batch[True],
        "batch64_observer_steps_per_s": batch_size * round(batch_horizon / dt) / batch[True],
        "batch64_no_observer_sim_s_per_s_per_run": batch_size * batch_horizon / batch[False],
        "batch64_observer_marginal_us_per_run_step": marginal_us(
            batch[True], batch[False], batch_horizon, batch_size
        ),
        "compile_s": compile_s,
        "notes": (
            "sim_s_per_s and observer_steps_per_s are of the closed loop with the observer "
            "(plant, controller and observer; one observer step of observer_substeps RK4 steps "
            "per sample); no_observer_* the same loop without it; marginal_* = (with - without) "
            "/ steps. JAX runs record every "
            f"{save_every}th sample; horizons: numpy {numpy_horizon} s, single "
            f"{single_horizon} s, batch {batch_horizon} s; best of {repeats} "
            f"(numpy {numpy_repeats})"
        ),
    }
    out["ratio_single_vs_numpy"] = out["single_sim_s_per_s"] / out["numpy_sim_s_per_s"]
    out["ratio_batch64_vs_single"] = out["batch64_sim_s_per_s_per_run"] / out["single_sim_s_per_s"]
    out["ratio_observer_slowdown_numpy"] = numpy_s / numpy_plain_s
    out["ratio_observer_slowdown_single"] = single_s / single_plain_s
    out["ratio_observer_slowdown_batch64"] = batch[True] / batch[False]
    return out


def bench_isolability(repeats: int, quick: bool) -> dict:
    """Jacobians of the order-3 output map per trajectory sample: JAX (jit + vmap) against
    the SymPy-lambdified map evaluated sample by sample, on the nominal trajectory."""
    import sympy_spacecraft

    from mirrorfdi import geometry

    order = 3
    system = sc.Spacecraft()
    traj = sc.nominal_samples(sample_step=0.1, horizon=10.0 if quick else 60.0)
    xs, us = traj.x, traj.u_cmd
    n = int(xs.shape[0])
    console.print(f"isolability: SymPy derivation of the order-{order} map ...")
    start = time.perf_counter()
    c_fun, fa_fun = sympy_spacecraft.output_map(order, outputs=6)
    derive_s = time.perf_counter() - start
    xs_np, us_np = np.asarray(xs), np.asarray(us)
    sympy_s = best_of(lambda: sympy_spacecraft.evaluate(c_fun, fa_fun, xs_np, us_np), repeats)

    console.print("isolability: JAX Jacobians and full analysis ...")
    jac = jax.jit(jax.vmap(lambda x, u: geometry.output_jacobians(system, x, u, order=order)))
    start = time.perf_counter()
    jax.block_until_ready(jac(xs, us))
    jac_compile_s = time.perf_counter() - start
    jax_s = best_of(lambda: jac(xs, us), repeats)
    c_ref, fa_ref = sympy_spacecraft.evaluate(c_fun, fa_fun, xs_np, us_np)
    c_jax, fa_jax, _ = jac(xs, us)
    agreement = max(
        float(np.abs(np.asarray(c_jax) - c_ref).max() / np.abs(c_ref).max()),
        float(np.abs(np.asarray(fa_jax) - fa_ref).max() / np.abs(fa_ref).max()),
    )
    geometry.isolability_along(system, traj.t, xs, us, order=order)  # compile
    full_s = best_of(
        lambda: geometry.isolability_along(system, traj.t, xs, us, order=order).angles, repeats
    )
    return {
        "order": order,
        "outputs": 6,
        "n_samples": n,
        "jax_us_per_sample": 1e6 * jax_s / n,
        "sympy_us_per_sample": 1e6 * sympy_s / n,
        "ratio_sympy_vs_jax": sympy_s / jax_s,
        "jax_full_analysis_us_per_sample": 1e6 * full_s / n,
        "jax_compile_s": jac_compile_s,
        "sympy_derive_s": derive_s,
        "max_relative_difference": agreement,
        "notes": (
            "Jacobians C_R and F_a of the order-3 output map (p = 6) at each nominal sample; "
            "full analysis = Jacobians, residue bases and every angle (paper variant)"
        ),
    }


SECTIONS = {
    "simulate": bench_simulate,
    "observer": bench_observer_learned,
    "observer_primal": lambda repeats, quick: estimators.bench_estimator(
        "observer_primal", repeats, quick
    ),
    "observer_fixed": bench_observer,
    "ekf": lambda repeats, quick: estimators.bench_estimator("ekf", repeats, quick),
    "ukf": lambda repeats, quick: estimators.bench_estimator("ukf", repeats, quick),
    "filterpy_ukf": estimators.bench_filterpy,
    "isolability": bench_isolability,
    "compile": bench_compile,
    "diagnose": bench_diagnose,
    "campaign": bench_campaign,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/latest.json"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="short horizons, for a smoke run")
    parser.add_argument(
        "--only",
        action="append",
        choices=list(SECTIONS),
        metavar="SECTION",
        help=f"run only this section (repeatable; one of {', '.join(SECTIONS)}); default: all",
    )
    args = parser.parse_args()
    sections = [name for name in SECTIONS if args.only is None or name in args.only]

    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results["machine"] = machine()
    console.print("float64 matrix-multiply peak (NumPy) ...")
    results["matmul_peak_gflops"] = estimators.matmul_peak_gflops()
    for name in sections:
        results[name] = SECTIONS[name](args.repeats, args.quick)
        # the roofline of the run each section was measured in (--only keeps older sections)
        results[name]["matmul_peak_gflops_same_run"] = results["matmul_peak_gflops"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")

    console.print(f"matmul_peak_gflops: {results['matmul_peak_gflops']:,.3g}")
    for section in sections:
        table = Table(title=f"{section} (written to {args.out})")
        table.add_column("key")
        table.add_column("value", justify="right")
        for key, value in results[section].items():
            if isinstance(value, float):
                table.add_row(key, f"{value:,.3g}")
        console.print(table)


if __name__ == "__main__":
    main()
