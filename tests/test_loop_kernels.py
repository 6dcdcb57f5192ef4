"""Loops compiled whole on the CPU (`mirrorfdi.enable_single_kernel_loops`): the flag it writes,
when it takes effect, what XLA then compiles, and that the results do not move beyond
rounding. XLA reads its flags once per process, when the backend starts, so each setting
is checked in a fresh process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mirrorfdi._core.compilation import (
    LOOP_BYTES,
    LOOP_OPTION,
    backend_options,
    with_loop_option,
)

OURS = f"--xla_backend_extra_options={LOOP_OPTION}=7"


@pytest.mark.parametrize(
    "flags, expected",
    [
        ("", OURS),
        ("--xla_cpu_enable_fast_math=false", f"--xla_cpu_enable_fast_math=false {OURS}"),
        # left as written, quotes and spaces included: XLA merges repeated extra options
        (
            '  --xla_backend_extra_options="a=1"  --x="p  q" ',
            f'--xla_backend_extra_options="a=1"  --x="p  q" {OURS}',
        ),
    ],
)
def test_the_option_is_appended_to_the_flags_as_written(flags, expected):
    assert with_loop_option(flags, 7) == expected


@pytest.mark.parametrize(
    "flags, expected",
    [
        ("", {}),
        (f"--xla_dump_to=/tmp/{LOOP_OPTION}", {}),  # the name alone is not the option
        ('--xla_backend_extra_options="a=1" --x=2', {"a": "1"}),
        (f"--xla_backend_extra_options=a=1,{LOOP_OPTION}=5 {OURS}", {"a": "1", LOOP_OPTION: "7"}),
        (f'--xla_backend_extra_options={LOOP_OPTION}=5 "unbalanced', {LOOP_OPTION: "5"}),
    ],
)
def test_the_backend_options_are_read_from_the_flags(flags, expected):
    assert backend_options(flags) == expected


def fresh_env(flags: str | None) -> dict:
    """This environment without XLA's flags (the test process sets them) and without the
    tests' compilation cache, so that each subprocess compiles under its own flags."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS" and not k.startswith("JAX_")}
    if flags is not None:
        env["XLA_FLAGS"] = flags
    return env


# A loop whose carry is 1024 float64 numbers (8 KiB per iteration, above XLA's default of
# 1024 bytes): compiled whole only with the option. (No matrix product: XLA hands a large one
# to its YNNPACK fusions, a custom kernel that keeps a loop kernel by kernel.)
PROBE = """
import json, os, sys, warnings
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import mirrorfdi
if sys.argv[1] == "started":
    jax.devices()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    took = mirrorfdi.enable_single_kernel_loops() if sys.argv[1] != "off" else None

def f(a):
    return jax.lax.scan(lambda c, _: (jnp.tanh(c[::-1] * 1.01 + c), None), a, None, length=5)[0]

compiled = jax.jit(f).lower(jnp.ones(1024)).compile()
print(json.dumps({
    "took": took,
    "warnings": [str(w.message) for w in caught],
    "flags": os.environ.get("XLA_FLAGS", ""),
    "whole": "xla_cpu_small_call" in compiled.as_text(),
}))
"""


def run_script(script: str, argument, flags: str | None) -> dict:
    """What ``script`` prints last (JSON), run in a fresh process under XLA flags ``flags``."""
    done = subprocess.run(
        [sys.executable, "-c", script, str(argument)],
        env=fresh_env(flags),
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    return json.loads(done.stdout.splitlines()[-1])


def probe(mode: str, flags: str | None = None) -> dict:
    return run_script(PROBE, mode, flags)


def test_loops_are_compiled_whole_only_when_asked_before_the_backend_starts():
    off = probe("off")
    assert not off["whole"] and off["flags"] == ""

    on = probe("on", "--xla_cpu_enable_fast_math=false")
    assert on["took"] and not on["warnings"] and on["whole"]
    assert on["flags"] == with_loop_option("--xla_cpu_enable_fast_math=false", LOOP_BYTES)

    merged = probe("on", '--xla_backend_extra_options="xla_cpu_disable_loop_unrolling=false"')
    assert merged["took"] and merged["whole"]  # the user's extra options and ours, both read

    late = probe("started")  # too late: said, and nothing changed
    assert late["took"] is False and not late["whole"] and late["flags"] == ""
    assert "after JAX's backend started" in late["warnings"][0]

    kept = probe("on", f"--xla_backend_extra_options={LOOP_OPTION}=1024")  # the user's value
    assert kept["took"] and kept["flags"] == f"--xla_backend_extra_options={LOOP_OPTION}=1024"
    assert not kept["whole"]


# the tests' own helper, from this folder (the fresh process runs from wherever pytest does)
RUN = f"""
import json, sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
import jax, numpy as np
import mirrorfdi
mirrorfdi.enable_x64()
from helpers import learned_observer_run
run = learned_observer_run(n_steps=1600, save_every=20)
compiled = jax.jit(run).lower(jax.random.key(3)).compile()
traj = compiled(jax.random.key(3))
np.savez(sys.argv[1], traj.x, *jax.tree.leaves(traj.observer))
print(json.dumps({{"loops_whole": compiled.as_text().count('xla_cpu_small_call="true"')}}))
"""


def test_whole_loops_compute_the_observer_run_of_kernel_by_kernel_loops(tmp_path):
    """Scenario B with the learned MD observer past its 1 s warm-up (the weights adapting),
    once with XLA's default of 1024 bytes and once with `LOOP_BYTES`, which compiles more of
    its loops whole: the same arithmetic, generated as different machine code (XLA fuses and
    vectorises a whole loop apart from its kernels), so the runs agree to rounding. Measured
    over 3 s: 5e-13 of each array's scale; the bound, 1e-11, leaves room for it to grow."""
    runs, whole = {}, {}
    for value in (1024, LOOP_BYTES):
        runs[value] = tmp_path / f"{value}.npz"
        flags = f"--xla_backend_extra_options={LOOP_OPTION}={value}"
        whole[value] = run_script(RUN, runs[value], flags)["loops_whole"]
    assert whole[LOOP_BYTES] > whole[1024]  # the two programs are compiled apart
    default, compiled_whole = np.load(runs[1024]), np.load(runs[LOOP_BYTES])
    assert len(default.files) > 3  # the plant's states and the observer's arrays
    for key in default.files:
        scale = np.abs(default[key]).max()
        difference = np.abs(compiled_whole[key] - default[key]).max()
        assert difference <= 1e-11 * scale, (key, difference / scale)
