"""Trained estimators on disk: ``actuator.eqx`` and ``sensor.eqx`` (equinox leaves) beside
``metadata.json`` (system name and dimensions, input normalisation, sizes, training mode,
data seed, package versions). Loading checks the metadata against the system first."""

import json
import platform
from importlib import metadata as importlib_metadata
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import ConfigurationError
from .._core.numerics import device_array
from ._networks import FaultEstimator, LearnedFeatures

FILES = {"actuator": "actuator.eqx", "sensor": "sensor.eqx"}


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for name in ("mirrorfdi", "jax", "equinox", "optax", "numpy"):
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:  # pragma: no cover
            out[name] = None
    return out


def _leaf(f, like):
    """A saved leaf: an array is transferred as it was saved (`device_array`), not lifted by
    a compiled program per shape, as equinox's default filter does."""
    if isinstance(like, (jax.Array, jax.ShapeDtypeStruct)):
        return device_array(np.load(f))
    return eqx.default_deserialise_filter_spec(f, like)


def _identity(system) -> dict:
    return {
        "name": type(system).__name__,
        "n_states": system.n_states,
        "n_inputs": system.n_inputs,
        "n_actuator_faults": system.n_actuator_faults,
        "n_sensor_faults": system.n_sensor_faults,
    }


def save_estimators(
    directory: Path, system, actuator: FaultEstimator, sensor: FaultEstimator, info: dict
) -> None:
    """Write both estimators and the metadata (``info`` adds mode, data seed, losses...)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta = {"system": _identity(system), "versions": _versions(), **info, "networks": {}}
    for name, est in (("actuator", actuator), ("sensor", sensor)):
        eqx.tree_serialise_leaves(directory / FILES[name], est)
        first, _, last = est.features.layers
        meta["networks"][name] = {
            "n_in": first.in_features,
            "hidden": first.out_features,
            "n_learned": last.out_features,
            "passthrough": list(est.features.passthrough),
            "passthrough_scale": [float(v) for v in est.features.passthrough_scale],
            "n_features": est.features.n_features,
            "n_outputs": int(est.w.shape[1]),
            "input_mean": [float(v) for v in est.features.input_mean],
            "input_std": [float(v) for v in est.features.input_std],
        }
    (directory / "metadata.json").write_text(json.dumps(meta, indent=2) + "\n")


def load_estimators(directory: Path, system) -> tuple[FaultEstimator, FaultEstimator, dict]:
    """``(actuator, sensor, metadata)`` from ``directory``; raises `ConfigurationError` if
    the files are missing or were trained for another system or other dimensions."""
    directory = Path(directory)
    meta_path = directory / "metadata.json"
    if not meta_path.is_file():
        raise ConfigurationError(f"no trained estimators in {directory} (no metadata.json).")
    meta = json.loads(meta_path.read_text())
    expected, found = _identity(system), meta.get("system", {})
    if found != expected:
        diff = {k: (found.get(k), v) for k, v in expected.items() if found.get(k) != v}
        detail = ", ".join(f"{k}: trained {a!r}, this system {b!r}" for k, (a, b) in diff.items())
        raise ConfigurationError(
            f"the estimators in {directory} were trained for another system ({detail})."
        )
    out = []
    for name, width in (("actuator", system.n_actuator_faults), ("sensor", system.n_sensor_faults)):
        net = meta["networks"][name]
        if net["n_in"] != system.n_states + system.n_inputs or net["n_outputs"] != width:
            raise ConfigurationError(
                f"the {name} network of {directory} takes {net['n_in']} inputs and gives "
                f"{net['n_outputs']} outputs; this system needs "
                f"{system.n_states + system.n_inputs} and {width}."
            )
        # Only the shapes of the skeleton matter: every array leaf is read from disk. Shapes
        # spare the random initialisation its compilations (seconds per load).
        skeleton = eqx.filter_eval_shape(
            lambda net=net: FaultEstimator(
                features=LearnedFeatures(
                    net["n_in"],
                    net["hidden"],
                    net["n_learned"],
                    input_mean=jnp.zeros(net["n_in"]),
                    input_std=jnp.ones(net["n_in"]),
                    key=jax.random.key(0),
                    passthrough=tuple(net.get("passthrough", ())),
                ),
                w=jnp.zeros((net["n_features"], net["n_outputs"])),
            )
        )
        out.append(
            eqx.tree_deserialise_leaves(directory / FILES[name], skeleton, filter_spec=_leaf)
        )
    return out[0], out[1], meta
