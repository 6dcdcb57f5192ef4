r"""Training data for the fault estimators: batched closed-loop runs of random fault scenarios.

Each run draws a scenario from a `ScenarioDistribution`, simulates the closed loop (with
measurement noise) and records, every ``sample_every`` steps, the true state $x$, the
command $u$ and the true faults $f_a$, $f_s$. The networks' inputs are the state *as an
observer would estimate it*: $x$ plus Gaussian perturbations of ``state_perturbation`` std
(so the networks see estimation errors), and $u$. Everything is drawn from ``seed``: the same
spec regenerates the same arrays bit for bit, and `load_or_generate` reuses a file written
for the same spec.
"""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import ConfigurationError
from ..simulation import AbstractController, Noise, parallel_vmap, simulate
from ..systems import AbstractControlAffineSystem, ScenarioDistribution, sample_scenarios

SPLITS = ("train", "validation", "test")


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """What to simulate. Counts are scenarios per split; times in seconds; noise std in the
    outputs' units; ``state_perturbation`` one std per state (the states' units)."""

    n_train: int = 192
    n_validation: int = 32
    n_test: int = 32
    horizon: float = 60.0
    dt: float = 1e-3
    sample_every: int = 50
    measurement_noise: tuple[float, ...] = ()
    state_perturbation: tuple[float, ...] = ()
    seed: int = 0
    distribution: ScenarioDistribution = ScenarioDistribution()

    def to_json(self) -> dict:
        out = dataclasses.asdict(self)
        out["distribution"] = dataclasses.asdict(self.distribution)
        return json.loads(json.dumps(out))


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Arrays per split, each (n_scenarios, n_samples, width): ``x`` true state, ``x_in``
    perturbed state (the network input), ``u`` command, ``fa``, ``fs`` true faults; ``t``
    (n_samples,) the sample times."""

    spec: DatasetSpec
    t: np.ndarray
    splits: dict[str, dict[str, np.ndarray]]

    def save(self, path: Path, extra: dict | None = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"{s}/{k}": v for s, d in self.splits.items() for k, v in d.items()}
        with open(path, "wb") as f:
            np.savez_compressed(f, t=self.t, **arrays)
        meta = {**self.spec.to_json(), **(extra or {})}
        path.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")

    @classmethod
    def load(cls, path: Path, spec: DatasetSpec) -> "Dataset":
        path = Path(path)
        with np.load(path) as f:
            t = np.asarray(f["t"])
            splits = {s: {} for s in SPLITS}
            for name in f.files:
                if "/" in name:
                    split, key = name.split("/", 1)
                    splits[split][key] = np.asarray(f[name])
        return cls(spec=spec, t=t, splits=splits)


def _split_seeds(seed: int) -> dict[str, int]:
    # one independent stream per split, so growing one split leaves the others unchanged
    return {split: seed * 1000 + i for i, split in enumerate(SPLITS)}


def generate_dataset(
    system: AbstractControlAffineSystem,
    controller: AbstractController,
    x0,
    spec: DatasetSpec,
    *,
    setup=None,
    chunk: int = 32,
    progress=None,
) -> Dataset:
    """Simulate the spec's scenarios in batches of ``chunk``, one batch per core at a time
    (`mirrorfdi.simulation.parallel_vmap`; ``progress(done, total)`` is called after each).
    ``setup(key) -> (controller, x0)``, if given, draws each run's own controller (e.g. its
    reference) and initial state, so that the state is not a clock of the scenario's time.
    Raises `ConfigurationError` for a split without runs or noise or perturbation sizes that
    do not match the system, and `DivergenceError` if a run diverged (runs numbered over the
    splits in order: train, validation, test)."""
    n, p = system.n_states, system.n_outputs
    counts = dict(zip(SPLITS, (spec.n_train, spec.n_validation, spec.n_test)))
    for split, count in counts.items():
        if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
            raise ConfigurationError(
                f"n_{split} must be a whole number of runs >= 1, got {count!r}."
            )
    for name, value, size in (
        ("measurement_noise", spec.measurement_noise, p),
        ("state_perturbation", spec.state_perturbation, n),
    ):
        if len(value) not in (0, 1, size):
            raise ConfigurationError(f"{name} needs 1 or {size} values, got {len(value)}.")
    noise_std = np.broadcast_to(np.asarray(spec.measurement_noise or 0.0, float), (p,))
    perturb = jnp.asarray(np.broadcast_to(np.asarray(spec.state_perturbation or 0.0, float), (n,)))
    n_steps = round(spec.horizon / spec.dt)
    if n_steps % spec.sample_every:
        raise ConfigurationError(
            f"sample_every {spec.sample_every} must divide the {n_steps} steps of the horizon."
        )
    noise = Noise(measurement_std=jnp.asarray(noise_std), process_std=jnp.zeros(n))
    x0 = None if x0 is None else jnp.asarray(x0, dtype=float)

    def one(scenario, key):
        k_sim, k_perturb, k_setup = jax.random.split(key, 3)
        run_controller, run_x0 = (controller, x0) if setup is None else setup(k_setup)
        traj = simulate(
            system,
            run_controller,
            scenario,
            run_x0,
            dt=spec.dt,
            n_steps=n_steps,
            noise=noise,
            key=k_sim,
            save_every=spec.sample_every,
        )
        x_in = traj.x + perturb[None, :] * jax.random.normal(k_perturb, traj.x.shape, traj.x.dtype)
        return traj, x_in

    drawn = []
    for split, seed in _split_seeds(spec.seed).items():
        scenarios = sample_scenarios(
            seed,
            counts[split],
            system.n_actuator_faults,
            system.n_sensor_faults,
            spec.horizon,
            spec.distribution,
        )
        drawn.append((scenarios, jax.random.split(jax.random.key(seed + 7), counts[split])))
    # every split's runs in one batch, in chunks of one size (one compiled program), one
    # chunk per core at a time
    scenarios, keys = jax.tree.map(lambda *a: jnp.concatenate(a), *drawn)
    traj, x_in = parallel_vmap(one, chunk=chunk, progress=progress)(scenarios, keys)
    traj.raise_if_diverged()
    splits, start = {}, 0
    for split in SPLITS:
        rows = slice(start, start + counts[split])
        splits[split] = {
            "x": np.asarray(traj.x[rows]),
            "x_in": np.asarray(x_in[rows]),
            "u": np.asarray(traj.u_cmd[rows]),
            "fa": np.asarray(traj.fa[rows]),
            "fs": np.asarray(traj.fs[rows]),
        }
        start = rows.stop
    t = np.asarray(traj.t[0])
    return Dataset(spec=spec, t=t, splits=splits)


def load_or_generate(path: Path, system, controller, x0, spec: DatasetSpec, **kwargs) -> Dataset:
    """The data set at ``path`` if it was written for ``spec`` (and the same ``setup``
    function, by name), else generate and write it."""
    path = Path(path)
    meta = path.with_suffix(".json")
    setup = kwargs.get("setup")
    extra = {"setup": None if setup is None else f"{setup.__module__}.{setup.__qualname__}"}
    if path.is_file() and meta.is_file():
        if json.loads(meta.read_text()) == {**spec.to_json(), **extra}:
            return Dataset.load(path, spec)
    data = generate_dataset(system, controller, x0, spec, **kwargs)
    data.save(path, extra)
    return data
