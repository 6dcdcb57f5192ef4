"""Strict JAX settings for every test: float64 on, implicit rank promotion is an error."""

import sys
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

# The NumPy reference loop under benchmarks/ doubles as an independent answer in the tests.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


@pytest.fixture
def spacecraft_setup():
    from mirrorfdi.casestudies import spacecraft as sc

    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    return sc, system, controller, sc.initial_state(system, controller.reference)
