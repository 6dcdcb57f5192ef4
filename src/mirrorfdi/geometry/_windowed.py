r"""Windowed isolability: what a window of output samples reveals about fault parameters.

The instantaneous test is conservative for multiplicative faults: the spacecraft's wheels
enter only through the body torque, so no wheel is ever isolable at an instant. Over a window
$[t_0, t_0 + T]$ the wheels' input histories differ, and the sampled outputs
$Y = (y(t_0), y(t_0 + \delta), \dots, y(t_0 + T))$ depend on each wheel's effectiveness
differently. The sensitivities $S = \partial Y / \partial p$ with respect to the fault
parameters $p$ (each actuator channel's effectiveness $\eta_i$, nominal 1, and a constant
bias $b_j$ on each sensor channel, nominal 0), computed by forward-mode differentiation
through the simulator, get the same principal-angle test as the instantaneous map: columns
scaled to unit norm, each parameter's column against the span of the others (and, in the
``"decoupled"`` variant, of $\partial Y / \partial x(t_0)$: the window's initial state is a
further unknown).

From the same $S$ (SI units) and white measurement noise of std $\sigma$ per sample on every
output, the Fisher information is $F = S^T S / \sigma^2$ and $F^{-1}$ bounds the covariance of
any unbiased estimator (Cramér–Rao): ``crlb_std`` with every parameter unknown, and
``crlb_std_single`` with one fault parameter unknown and the others known healthy (a perfect
sparsity prior; the initial state stays unknown in the decoupled variant).
"""

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from ..simulation import AbstractController, ReplayController, simulate
from ..systems import AbstractControlAffineSystem, FaultProfile, FaultScenario
from ._subspaces import min_principal_angle

Loop = Literal["open", "closed"]


@dataclasses.dataclass(frozen=True)
class WindowedIsolability:
    """Result of `windowed_isolability`. Angles in rad; ``crlb_*`` in parameter units."""

    parameter_names: tuple[str, ...]
    angles: np.ndarray
    rank: int
    condition_number: float
    crlb_std: np.ndarray
    crlb_std_single: np.ndarray
    sensitivities: np.ndarray
    t0: float
    window: float
    sample_step: float
    loop: str
    variant: str
    noise_std: float

    def to_json(self) -> dict:
        return {
            "t0_s": self.t0,
            "window_s": self.window,
            "sample_step_s": self.sample_step,
            "n_samples": int(round(self.window / self.sample_step)) + 1,
            "loop": self.loop,
            "variant": self.variant,
            "noise_std": self.noise_std,
            "parameters": {
                name: {
                    "angle_deg": float(np.degrees(self.angles[k])),
                    # null: not identifiable from this window (an infinite bound)
                    "crlb_std": _finite_or_none(self.crlb_std[k]),
                    "crlb_std_single": _finite_or_none(self.crlb_std_single[k]),
                }
                for k, name in enumerate(self.parameter_names)
            },
            "rank": self.rank,
            "condition_number": _finite_or_none(self.condition_number),
        }


def _finite_or_none(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def fault_parameter_names(system: AbstractControlAffineSystem) -> tuple[str, ...]:
    """``eta1..`` for actuator channels, ``b_<sensor channel name>`` for sensor channels."""
    return tuple(f"eta{i + 1}" for i in range(system.n_actuator_faults)) + tuple(
        f"b_{name.replace(' ', '_')}" for name in system.sensor_fault_names
    )


def _constant_scenario(eta, bias, t_start) -> FaultScenario:
    # A finite start: the profile's drift and sinusoid terms are 0 * (t - start), NaN at inf.
    always = dict(start=t_start, end=math.inf)
    return FaultScenario(
        effectiveness_loss=tuple(FaultProfile(offset=1.0 - e, **always) for e in eta),
        actuator_bias=tuple(None for _ in eta),
        sensor=tuple(FaultProfile(offset=b, **always) for b in bias),
    )


def window_sensitivities(
    system: AbstractControlAffineSystem,
    controller: AbstractController,
    x_start,
    t_start: float,
    *,
    window: float,
    dt: float,
    sample_step: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``(S_faults, S_state)``: sensitivities of the sampled outputs over the window to the
    fault parameters (columns: eta, then sensor biases) and to the window's initial state,
    shapes (n_samples * n_outputs, q) and (n_samples * n_outputs, n_states)."""
    every = round(sample_step / dt)
    n_steps = round(window / dt)
    if every < 1 or n_steps % every or abs(every * dt - sample_step) > 1e-12:
        raise ValueError(
            f"sample_step {sample_step} s and window {window} s must be whole multiples of "
            f"dt = {dt} s, the window of the sample step."
        )
    qa, qs = system.n_actuator_faults, system.n_sensor_faults
    x_start = jnp.asarray(x_start, dtype=float)

    def outputs(eta, bias, dx0):
        traj = simulate(
            system,
            controller,
            _constant_scenario(eta, bias, t_start),
            x_start + dx0,
            dt=dt,
            n_steps=n_steps,
            t0=t_start,
            save_every=every,
        )
        return traj.y.reshape(-1)

    eta0, bias0 = jnp.ones(qa), jnp.zeros(qs)
    dx0 = jnp.zeros(system.n_states)
    s_eta, s_bias, s_x = jax.jacfwd(outputs, argnums=(0, 1, 2))(eta0, bias0, dx0)
    return np.concatenate([np.asarray(s_eta), np.asarray(s_bias)], axis=1), np.asarray(s_x)


def windowed_isolability(
    system: AbstractControlAffineSystem,
    controller: AbstractController,
    nominal,
    *,
    t0: float,
    window: float,
    loop: Loop = "open",
    variant: str = "paper",
    sample_step: float = 0.01,
    noise_std: float = 1e-4,
) -> WindowedIsolability:
    """The windowed test on a fault-free ``nominal`` `Trajectory` recorded at every step.

    ``loop="open"`` replays the recorded commands (a fault changes the output but not the
    input); ``"closed"`` runs ``controller`` on the measured outputs, so faults also act
    through the feedback. The window starts on the recorded state at ``t0``.
    """
    if loop not in ("open", "closed"):
        raise ValueError(f"loop must be 'open' or 'closed', got {loop!r}.")
    if variant not in ("paper", "decoupled"):
        raise ValueError(f"variant must be 'paper' or 'decoupled', got {variant!r}.")
    if noise_std <= 0:
        raise ValueError(f"noise_std must be positive, got {noise_std}.")
    t = np.asarray(nominal.t)
    dt = float(nominal.dt)
    if not np.allclose(np.diff(t), dt):
        raise ValueError("the nominal trajectory must be recorded at every step (save_every=1).")
    k0 = int(round((t0 - t[0]) / dt))
    if not 0 <= k0 < t.size or k0 + round(window / dt) >= t.size:
        raise ValueError(
            f"the window [{t0}, {t0 + window}] s must lie inside the recorded [{t[0]}, {t[-1]}] s."
        )
    if loop == "open":
        controller = ReplayController(t[k0], dt, np.asarray(nominal.u_cmd)[k0:])
    s_faults, s_state = window_sensitivities(
        system,
        controller,
        np.asarray(nominal.x)[k0],
        float(t[k0]),
        window=window,
        dt=dt,
        sample_step=sample_step,
    )
    q = s_faults.shape[1]
    unit = s_faults / np.maximum(np.linalg.norm(s_faults, axis=0), 1e-300)
    extra = s_state / np.maximum(np.linalg.norm(s_state, axis=0), 1e-300)
    extra = extra if variant == "decoupled" else np.zeros((s_faults.shape[0], 0))
    angles = np.array(
        [
            float(
                min_principal_angle(unit[:, [k]], np.concatenate([np.delete(unit, k, 1), extra], 1))
            )
            for k in range(q)
        ]
    )
    tested = np.concatenate([unit, extra], axis=1)
    sv = np.linalg.svd(tested, compute_uv=False)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    # Cramér–Rao by the Schur complement of the Fisher matrix: the bound on parameter k is
    # sigma / (||s_k|| sin theta_k), theta_k the angle of its column to the other unknowns'
    # span. It is exact, stable, and infinite when the parameter is not identifiable.
    norms = np.linalg.norm(s_faults, axis=0)
    single_angles = np.array(
        [
            float(min_principal_angle(unit[:, [k]], extra)) if extra.size else math.pi / 2
            for k in range(q)
        ]
    )
    return WindowedIsolability(
        parameter_names=fault_parameter_names(system),
        angles=angles,
        rank=rank,
        condition_number=float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf,
        crlb_std=_crlb(noise_std, norms, angles),
        crlb_std_single=_crlb(noise_std, norms, single_angles),
        sensitivities=s_faults,
        t0=float(t[k0]),
        window=window,
        sample_step=sample_step,
        loop=loop,
        variant=variant,
        noise_std=noise_std,
    )


#: sin(theta) below this counts as zero: the parameter is not identifiable (bound infinite).
_SIN_FLOOR = 1e-12


def _crlb(noise_std, norms, angles):
    sines = np.sin(angles)
    with np.errstate(divide="ignore"):
        return np.where((sines > _SIN_FLOOR) & (norms > 0), noise_std / (norms * sines), np.inf)
