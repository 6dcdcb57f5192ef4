r"""Case study: the three-tank benchmark of fault diagnosis (`ThreeTank`, docs/threetank.md).

Two pumps hold the end tanks' levels on slowly varying set-points (`LevelController`, a
proportional law on a feed-forward of the steady flows); the middle tank follows. Faults:
a pump's loss of effectiveness, a level sensor's bias. Scenarios: ``"nominal"`` and
``"demo"``, pump 1 at 60 % from 600 s and the middle tank's sensor reading 2 cm high over
[900, 1500] s, both at once between 900 and 1500 s.
"""

import math
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..._core.types import Input, Output, Scalar, State
from ...simulation import AbstractController, Noise
from ...systems import FaultScenario, loss_of_effectiveness, step
from ._model import MAX_FLOW, MAX_LEVEL, OUTFLOW, TANK_AREA, ThreeTank, signed_root
from ._reproduce import METHODS, reproduce

__all__ = [
    "CASE_FILE",
    "DT",
    "HORIZON",
    "METHODS",
    "MAX_FLOW",
    "MAX_LEVEL",
    "NOISE_STD",
    "OUTFLOW",
    "SCENARIOS",
    "TANK_AREA",
    "LevelController",
    "SetPoints",
    "ThreeTank",
    "initial_state",
    "measurement_noise",
    "nominal_samples",
    "operator_telemetry",
    "random_scenario",
    "reproduce",
    "run_scenario",
    "scenario",
    "signed_root",
]

#: The case file of this benchmark (`mirrorfdi.diagnosis.load_case`).
CASE_FILE = Path(__file__).with_name("case.toml")
DT = 0.1  # s: the levels move on time scales of 20 to 100 s
HORIZON = 1800.0  # s
SCENARIOS = ("nominal", "demo")
NOISE_STD = 5e-4  # m: a level sensor's white noise in the demo (0.5 mm)


class SetPoints(eqx.Module):
    r"""Set-points of the end tanks' levels (m): $r_i(t) = c_i + a_i \sin(2\pi t / T_i +
    \varphi_i)$, slow against the tanks so that the loop follows them, varied so that a
    pump's loss of effectiveness and a flow bias differ in the data."""

    centre: Float[Array, " 2"]
    amplitude: Float[Array, " 2"]
    period: Float[Array, " 2"]
    phase: Float[Array, " 2"]

    def __init__(
        self, centre=(0.5, 0.2), amplitude=(0.05, 0.03), period=(600.0, 900.0), phase=(0.0, 1.0)
    ):
        self.centre = jnp.asarray(centre, dtype=float)
        self.amplitude = jnp.asarray(amplitude, dtype=float)
        self.period = jnp.asarray(period, dtype=float)
        self.phase = jnp.asarray(phase, dtype=float)

    def __call__(self, t: Scalar) -> Float[Array, " 2"]:
        return self.centre + self.amplitude * jnp.sin(2 * math.pi * t / self.period + self.phase)


class LevelController(AbstractController):
    r"""$u = \mathrm{sat}_{[0, Q_{max}]}\big(Q^*(r) + K (r - (y_1, y_2))\big)$: the steady
    flows $Q^*$ of the model at the set-points $r(t)$ (the middle level consistent), plus a
    proportional correction of the end tanks' *measured* levels; $K = A / \tau$ closes each
    loop with a time constant $\tau$ = 20 s."""

    model: ThreeTank
    gain: Float[Array, " 2"]
    max_flow: Scalar
    setpoints: SetPoints

    def __init__(self, model: ThreeTank, *, time_constant=20.0, max_flow=MAX_FLOW, setpoints=None):
        self.model = model
        self.gain = jnp.full(2, 1.0) * model.area / time_constant
        self.max_flow = jnp.asarray(max_flow, dtype=float)
        self.setpoints = SetPoints() if setpoints is None else setpoints

    def levels(self, t: Scalar) -> Float[Array, " 3"]:
        """The three levels of the set-points at ``t`` (m)."""
        r = self.setpoints(t)
        return jnp.stack([r[0], r[1], self.model.consistent_middle(r[0], r[1])])

    def __call__(self, t: Scalar, y: Output) -> Input:
        r = self.setpoints(t)
        feed = self.model.steady_inflows(self.levels(t))
        return jnp.clip(feed + self.gain * (r - y[:2]), 0.0, self.max_flow)


def scenario(name: str) -> FaultScenario:
    """``"nominal"``: healthy; ``"demo"``: pump 1 eta = 0.6 from 600 s on, the middle
    tank's level sensor +0.02 m on [900, 1500] s."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}: expected one of {', '.join(SCENARIOS)}.")
    if name == "nominal":
        return FaultScenario.healthy(2, 3)
    return FaultScenario.build(
        2,
        3,
        effectiveness={0: loss_of_effectiveness(0.6, 600.0)},
        sensor={2: step(0.02, 900.0, 1500.0)},
    )


def random_scenario(seed: int) -> tuple[FaultScenario, dict]:
    """A pump's loss and a sensor's bias at once, drawn from ``seed``: pump j (either) at
    eta in U(0.5, 0.8) from U(300, 900) s on; level sensor i (any) biased by +-U(1, 3) cm
    from U(300, 1000) s for U(300, 600) s. Returns the scenario and what was drawn."""
    rng = np.random.default_rng(seed)
    pump, eta, onset = int(rng.integers(2)), rng.uniform(0.5, 0.8), rng.uniform(300, 900)
    level = int(rng.integers(3))
    bias = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 0.03))
    start = rng.uniform(300, 1000)
    end = start + rng.uniform(300, 600)
    drawn = {
        "pump": pump,
        "eta": float(eta),
        "pump_onset_s": float(onset),
        "level": level,
        "bias_m": bias,
        "bias_window_s": [float(start), float(end)],
    }
    chosen = FaultScenario.build(
        2,
        3,
        effectiveness={pump: loss_of_effectiveness(float(eta), float(onset))},
        sensor={level: step(bias, float(start), float(end))},
    )
    return chosen, drawn


def initial_state(controller: LevelController | None = None) -> State:
    """The levels of the set-points at t = 0: the loop starts at rest."""
    controller = LevelController(ThreeTank()) if controller is None else controller
    return controller.levels(0.0)


def measurement_noise(std: float = NOISE_STD) -> Noise:
    """White noise of ``std`` (m) on every level sensor; no process noise."""
    return Noise(measurement_std=jnp.full(3, float(std)), process_std=jnp.zeros(3))


def run_scenario(
    name: str,
    *,
    horizon: float = HORIZON,
    dt: float = DT,
    noise_std: float = 0.0,
    seed: int = 0,
    observer=None,
    save_every: int = 1,
    plant: ThreeTank | None = None,
    faults: FaultScenario | None = None,
):
    """Simulate scenario ``name`` in closed loop from rest at the set-points; ``noise_std``
    (m) on every level, drawn from ``seed``; ``plant`` replaces the simulated tanks (the
    controller keeps the model). Returns a `CaseStudyRun`; raises `DivergenceError` if the
    run diverged."""
    import jax

    from ...simulation import simulate
    from .. import CaseStudyRun

    n_steps = round(horizon / dt)
    if n_steps < 1 or abs(n_steps * dt - horizon) > 1e-9 * max(1.0, horizon):
        raise ValueError(f"horizon {horizon} s must be a whole number of steps dt = {dt} s.")
    model = ThreeTank()
    system = model if plant is None else plant
    controller = LevelController(model)
    chosen = (scenario(name) if faults is None else faults).uniform()
    traj = simulate(
        system,
        controller,
        chosen,
        initial_state(controller),
        dt=dt,
        n_steps=n_steps,
        noise=measurement_noise(noise_std),
        key=jax.random.key(seed),
        observer=observer,
        save_every=save_every,
    ).raise_if_diverged()
    reference = np.asarray(jax.vmap(controller.levels)(traj.t))[:, :2]
    return CaseStudyRun(
        system=system,
        trajectory=traj,
        reference=reference,
        tracked=(0, 1),
        scale=100.0,
        unit="cm",
        input_unit="m^3/s",
    )


def nominal_samples(*, sample_step: float = 10.0, horizon: float = HORIZON, dt: float = DT):
    """The fault-free closed loop sampled every ``sample_step`` s (simulated at ``dt``): the
    operating points of the isolability analysis."""
    every = round(sample_step / dt)
    if every < 1 or abs(every * dt - sample_step) > 1e-9 * sample_step:
        raise ValueError(f"sample_step {sample_step} s must be a whole number of steps {dt} s.")
    return run_scenario("nominal", horizon=horizon, dt=dt, save_every=every).trajectory


def operator_telemetry(system: ThreeTank, trajectory, every: int = 1, **_) -> tuple[dict, dict]:
    """What the plant's data logger records, every ``every``-th sample: ``t``, then the
    levels and the pumps' commanded flows by the model's names (h1, h2, h3, Q1, Q2), and the
    truth at the same samples (t, eta, fa, fs, x)."""
    a = trajectory.arrays()
    pick = slice(None, None, every)
    columns = {"t": a["t"][pick]}
    columns |= {n: a["y"][pick, i] for i, n in enumerate(system.output_names)}
    columns |= {n: a["u_cmd"][pick, i] for i, n in enumerate(system.input_names)}
    truth = {k: a[k][pick] for k in ("t", "eta", "fa", "fs", "x")}
    return columns, truth
