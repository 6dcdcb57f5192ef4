"""Benchmark section ``campaign``: a campaign's throughput on each executor, side by side.

The same campaign (``RUNS`` fault runs after 2 calibration runs, chunks of 2, methods md, gd
and ukf, 30 s each, mismatch on) run by fresh `mirrorfdi campaign` processes into fresh
folders: on the local executor with 2 worker processes and on a local Ray instance with 2
workers, alternately ``repeats`` times (at least 2), the compilation cache filled first by
a campaign in this process. Per executor the best of its repeats:

- ``wall_s``: the whole command, start-up, Ray's start and every worker's compilation
  included;
- ``runs_per_minute``: the steady rate, runs stored between the first and the last fault
  chunk over the time between them (what a long campaign runs at).

``ray_over_local``: Ray's steady rate over the local executor's (1 = no overhead).
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

console = Console()
RUNS = 24


def _command(out: Path, runs: int, *options) -> list[str]:
    return [
        sys.executable, "-m", "mirrorfdi.cli", "campaign", "--out", str(out),
        "--runs", str(runs), "--calibration-runs", "2", "--chunk", "2", "--horizon", "30",
        "--methods", "md,gd,ukf", *options,
    ]  # fmt: skip


def _steady_rate(folder: Path) -> float:
    times = sorted(p.stat().st_mtime for p in (folder / "chunks").glob("fault-*.parquet"))
    runs = 2 * (len(times) - 1)  # chunks of 2
    return 60.0 * runs / (times[-1] - times[0])


def bench_campaign(repeats: int, quick: bool) -> dict:
    runs = 8 if quick else RUNS
    executors = {
        "local": ("--executor", "local", "--workers", "2"),
        "ray": ("--executor", "ray", "--workers", "2"),
    }
    out = {"runs": runs, "workers": 2, "methods": "md,gd,ukf", "horizon_s": 30.0}
    best = {name: {"wall_s": float("inf"), "runs_per_minute": 0.0} for name in executors}
    with tempfile.TemporaryDirectory(prefix="mirrorfdi-bench-campaign-") as tmp:
        tmp = Path(tmp)
        env = dict(os.environ)
        env.setdefault("JAX_COMPILATION_CACHE_DIR", str(tmp / "jax-cache"))
        console.print("campaign: filling the compilation cache ...")
        subprocess.run(_command(tmp / "warm", 2), env=env, check=True, capture_output=True)
        for k in range(max(2, repeats)):
            for name, options in executors.items():
                console.print(f"campaign: {name}, repeat {k + 1} ...")
                folder = tmp / f"{name}-{k}"
                start = time.perf_counter()
                done = subprocess.run(
                    _command(folder, runs, *options), env=env, capture_output=True, text=True
                )
                wall = time.perf_counter() - start
                if done.returncode:
                    raise RuntimeError(f"the {name} campaign failed:\n{done.stderr[-3000:]}")
                b = best[name]
                b["wall_s"] = min(b["wall_s"], wall)
                b["runs_per_minute"] = max(b["runs_per_minute"], _steady_rate(folder))
    for name, b in best.items():
        out[f"{name}_wall_s"] = b["wall_s"]
        out[f"{name}_runs_per_minute"] = b["runs_per_minute"]
    out["ray_over_local"] = best["ray"]["runs_per_minute"] / best["local"]["runs_per_minute"]
    out["ray_over_local_wall"] = best["local"]["wall_s"] / best["ray"]["wall_s"]
    return out
