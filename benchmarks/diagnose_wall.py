"""Benchmark section ``diagnose``: the wall time of a fresh `mirrorfdi diagnose` process.

The file: `mirrorfdi simulate spacecraft --scenario B --noise 1e-4 --telemetry-rate 100`
(60 s, 100 Hz, its telemetry.csv), diagnosed with the default options (MD, 6 calibration
runs matched to the file). ``wall_s`` is a fresh process with the command line's compilation
cache already filled by an earlier process (what every run after a machine's first costs),
start-up, reading, calibration, observer, report and figures included; ``cold_wall_s`` the
same with an empty cache (the first run on a machine). ``wheel_momentum_wall_s`` is the
warm figure on the file an operator sends: the plant with wheel momentum and wheel speeds
in the file, 100 Hz control, the attitude 10 mrad off at the start.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

console = Console()
MIRRORFDI = [sys.executable, "-m", "mirrorfdi.cli"]
COMMON = ["--noise", "1e-4", "--telemetry-rate", "100"]
FILES = {
    "plain": ["--scenario", "B", *COMMON],
    "wheel_momentum": [
        "--scenario",
        "B",
        "--wheel-momentum",
        "--control-rate",
        "100",
        "--attitude-offset",
        "0.01",
        "-0.008",
        "0.006",
        *COMMON,
    ],
}


def _run(args, env) -> None:
    done = subprocess.run(args, env=env, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(
            f"{' '.join(args[2:])} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}"
        )


def _timed(args, env) -> float:
    start = time.perf_counter()
    _run(args, env)
    return time.perf_counter() - start


def bench_diagnose(repeats: int, quick: bool) -> dict:
    """The section (``quick`` changes nothing: the file is 60 s either way)."""
    out = {"file": "Scenario B, 60 s, 100 Hz telemetry.csv, noise 1e-4", "method": "md"}
    with tempfile.TemporaryDirectory(prefix="mirrorfdi-bench-diagnose-") as tmp:
        tmp = Path(tmp)
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
        env["XDG_CACHE_HOME"] = str(tmp / "cache")  # a cache of this benchmark's own
        for name, options in FILES.items():
            console.print(f"diagnose: simulating the {name} file ...")
            folder = tmp / name
            _run([*MIRRORFDI, "simulate", "spacecraft", *options, "--out", str(folder)], env)
        for name in FILES:
            args = [*MIRRORFDI, "diagnose", str(tmp / name / "telemetry.csv")]
            args += ["--system", "spacecraft", "--out", str(tmp / f"d_{name}")]
            console.print(f"diagnose: the {name} file, fresh processes ...")
            cold = None
            if name == "plain":
                # the simulations filled part of the cache: start this one empty
                cold_env = env | {"XDG_CACHE_HOME": str(tmp / "cold")}
                cold = _timed(args, cold_env)
            warm = min(_timed(args, env) for _ in range(max(1, min(repeats, 2) + 1)))
            if name == "plain":
                out["wall_s"], out["cold_wall_s"] = warm, cold
            else:
                out[f"{name}_wall_s"] = warm
    out["notes"] = (
        "fresh `mirrorfdi diagnose` processes, default options; wall_s: best of the processes "
        "after the first (the compilation cache filled), cold_wall_s: an empty cache"
    )
    return out
