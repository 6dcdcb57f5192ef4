r"""The paper's adaptive observer (docs/observers.md), co-simulated in the simulator's slot.

$$\dot{\hat x} = f(\hat x) + g(\hat x)u + G_f(\hat x)\hat f_a + L(y - \hat y),\qquad
\hat y = h(\hat x) + E\hat f_s,$$
$\hat f_a = W_a^T\phi_a(\hat x, u)$, $\hat f_s = W_s^T\phi_s(\hat x, u)$, with $W_a$, $W_s$
moved by `mirrorfdi.adaptation.weight_rate` on $z = G_f(\hat x)^T M L r$ and $E^T r$.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.batching import looped_when_batched
from .._core.errors import ConfigurationError, ShapeError
from .._core.numerics import float_array, traced_once
from ..adaptation import AbstractMirrorMap, ElasticNet, Euclidean, dual_rate, weight_rate
from ..simulation import RK4, AbstractObserver
from ._features import AbstractFeatures

#: The most RK4 steps a ``step_share`` observer takes over one sample interval.
MAX_STEPS = 256


class ObserverState(eqx.Module):
    """State estimate, last-layer weights (their dual variables for a ``dual`` observer:
    `AdaptiveObserver.weights` gives the weights), and the time (s) from which the weights
    adapt."""

    x_hat: Float[Array, " n_states"]
    wa: Float[Array, "n_features_a n_actuator_faults"]
    ws: Float[Array, "n_features_s n_sensor_faults"]
    adapt_from: Float[Array, ""]

    @property
    def monitored(self):
        """What diverges when the observer does: the estimate and the weights, not the time
        stamp ``adapt_from`` (telemetry may run on epoch seconds)."""
        return self.x_hat, self.wa, self.ws


class AdaptiveObserver(AbstractObserver):
    r"""The observer with mirror-descent (or, with `Euclidean` maps, gradient) adaptation.

    ``gain`` L (n_states, n_outputs) and ``metric`` M (n_states, n_states) come from the
    contraction design (or any stabilising choice); ``gamma_*`` are per-channel rates;
    ``wa0``, ``ws0`` a trained prior for the last layers (zero when ``None``).
    ``actuator_mask``, ``sensor_mask`` (n_features, n_channels; 0 or 1, ``None`` for all 1)
    are structural zeros of $W_a$, $W_s$: where a mask is 0 the weight is zero and stays
    zero (`weight_rate`), so channel $j$'s estimate uses only the features its column of
    the mask keeps; a prior must be zero there too.
    ``substeps`` RK4 steps integrate each sample interval: the elastic-net law is stiff where
    a weight crosses the scale $\sqrt\epsilon$ (its curvature changes by
    $\alpha/(\beta\sqrt\epsilon)$ there), and one step per sample may not resolve it.
    ``step_share`` (None: a fixed ``substeps``) makes the count follow that stiffness sample
    by sample: each interval takes the fewest steps, at least ``substeps``, whose length
    $h$ keeps $h\,\lambda \le$ ``step_share`` for the sensor law's rate $\lambda$
    (`fastest_rate`) at the interval's start, at the Euler prediction of its end, and at
    its end (an interval whose end asks for more steps than it took is integrated again
    with as many).

    ``dual``: integrate the last layers in the dual variables $\Theta = \nabla\psi(W)$
    (`mirrorfdi.adaptation.dual_rate`, $W = \nabla\psi^*(\Theta)$): the same law in other
    coordinates, without the inverse Hessian that makes the primal form stiff; the state's
    ``wa`` and ``ws`` are then $\Theta_a$, $\Theta_s$ (`weights` maps them back).

    ``warmup`` (s): the last layers stay at their start for that long after the first
    sample (each step whose midpoint is past it adapts), while $L$ removes the state
    estimate's initial error. A constant offset of the state estimate and a constant sensor
    bias can give the same outputs (a yaw offset does in the case study: docs/geometry.md),
    so adaptation from the first sample learns part of the observer's own initial error as
    a fault, and only the sigma-modification removes it.
    """

    gain: Float[Array, "n_states n_outputs"]
    metric: Float[Array, "n_states n_states"]
    actuator_features: AbstractFeatures
    sensor_features: AbstractFeatures
    actuator_map: AbstractMirrorMap
    sensor_map: AbstractMirrorMap
    gamma_a: Float[Array, " n_actuator_faults"]
    gamma_s: Float[Array, " n_sensor_faults"]
    sigma_a: Float[Array, ""]
    sigma_s: Float[Array, ""]
    x_hat0: Float[Array, " n_states"]
    normalisation: Float[Array, ""] | None
    wa0: Float[Array, "n_features_a n_actuator_faults"] | None
    ws0: Float[Array, "n_features_s n_sensor_faults"] | None
    actuator_mask: Float[Array, "n_features_a n_actuator_faults"] | None
    sensor_mask: Float[Array, "n_features_s n_sensor_faults"] | None
    warmup: Float[Array, ""]
    substeps: int = eqx.field(static=True)
    dual: bool = eqx.field(static=True)
    step_share: float | None = eqx.field(static=True)

    def __init__(
        self,
        *,
        gain,
        actuator_features: AbstractFeatures,
        sensor_features: AbstractFeatures,
        gamma_a,
        gamma_s,
        x_hat0,
        metric=None,
        actuator_map: AbstractMirrorMap | None = None,
        sensor_map: AbstractMirrorMap | None = None,
        sigma_a=0.0,
        sigma_s=0.0,
        normalisation=None,
        wa0=None,
        ws0=None,
        actuator_mask=None,
        sensor_mask=None,
        substeps: int = 1,
        warmup=0.0,
        dual: bool = False,
        step_share: float | None = None,
    ):
        self.gain = float_array(gain)
        n = self.gain.shape[0]
        self.metric = float_array(np.eye(n) if metric is None else metric)
        self.actuator_features, self.sensor_features = actuator_features, sensor_features
        self.actuator_map = Euclidean() if actuator_map is None else actuator_map
        self.sensor_map = Euclidean() if sensor_map is None else sensor_map
        self.gamma_a = float_array(gamma_a, ndmin=1)
        self.gamma_s = float_array(gamma_s, ndmin=1)
        self.sigma_a = float_array(sigma_a)
        self.sigma_s = float_array(sigma_s)
        self.x_hat0 = float_array(x_hat0)
        self.normalisation = None if normalisation is None else float_array(normalisation)
        self.wa0 = None if wa0 is None else float_array(wa0)
        self.ws0 = None if ws0 is None else float_array(ws0)
        self.actuator_mask = _mask("actuator_mask", actuator_mask)
        self.sensor_mask = _mask("sensor_mask", sensor_mask)
        if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
            raise ValueError(f"substeps must be a positive int, got {substeps!r}.")
        self.substeps = substeps
        self.warmup = float_array(warmup)
        if self.warmup.shape != () or not np.asarray(self.warmup) >= 0.0:  # False for NaN too
            raise ValueError(f"warmup must be a time >= 0 in s, got {warmup!r}.")
        self.dual = bool(dual)
        for name, m in (("actuator_map", self.actuator_map), ("sensor_map", self.sensor_map)):
            if not self.dual and isinstance(m, ElasticNet) and _is_zero(m.eps):
                raise ConfigurationError(
                    f"{name} is an elastic net with eps = 0, whose curvature is unbounded at "
                    f"a zero column: the primal law (dual=False) cannot leave zero there. "
                    f"Use dual=True (exact at eps = 0) or eps > 0."
                )
        if step_share is not None and not (
            isinstance(step_share, (int, float))
            and not isinstance(step_share, bool)
            and 0.0 < step_share < math.inf
        ):
            raise ValueError(
                f"step_share must be a positive number (h times the fastest rate per RK4 "
                f"step) or None, got {step_share!r}."
            )
        self.step_share = None if step_share is None else float(step_share)

    def init(self, system, t0) -> ObserverState:
        wa_shape = (self.actuator_features.n_features, system.n_actuator_faults)
        ws_shape = (self.sensor_features.n_features, system.n_sensor_faults)
        for name, w, shape in (("wa0", self.wa0, wa_shape), ("ws0", self.ws0, ws_shape)):
            if w is not None and w.shape != shape:
                raise ShapeError(f"{name} must have shape {shape}, got {w.shape}.")
        for name, mask, prior, shape in (
            ("actuator_mask", self.actuator_mask, self.wa0, wa_shape),
            ("sensor_mask", self.sensor_mask, self.ws0, ws_shape),
        ):
            if mask is None:
                continue
            if mask.shape != shape:
                raise ShapeError(
                    f"{name} must have shape {shape} (features x channels), got {mask.shape}."
                )
            if prior is not None and np.any((np.asarray(mask) == 0.0) & (np.asarray(prior) != 0.0)):
                raise ConfigurationError(
                    f"the prior is nonzero where {name} is 0 (a weight the mask holds at zero)."
                )
        wa = jnp.zeros(wa_shape) if self.wa0 is None else self.wa0
        ws = jnp.zeros(ws_shape) if self.ws0 is None else self.ws0
        if self.dual:
            wa, ws = self.actuator_map.grad_potential(wa), self.sensor_map.grad_potential(ws)
        return ObserverState(
            x_hat=self.x_hat0,
            wa=wa,
            ws=ws,
            adapt_from=jnp.asarray(t0, dtype=float) + self.warmup,
        )

    def weights(self, state: ObserverState):
        """The last layers $(W_a, W_s)$ of ``state``: its own for the primal form,
        $\\nabla\\psi^*$ of its dual variables for a ``dual`` observer (a run's states, with
        a leading sample axis, too)."""
        if not self.dual:
            return state.wa, state.ws
        if state.wa.ndim == 3:  # a run's states
            return jax.vmap(self.weights)(state)
        wa = self.actuator_map.grad_conjugate(state.wa)
        ws = self.sensor_map.grad_conjugate(state.ws)
        # structural zeros stay exact whatever the map's inverse rounds to
        wa = wa if self.actuator_mask is None else self.actuator_mask * wa
        ws = ws if self.sensor_mask is None else self.sensor_mask * ws
        return wa, ws

    def estimates(self, system, state: ObserverState, u):
        """$(\\hat f_a, \\hat f_s)$ at this state and command."""
        del system
        wa, ws = self.weights(state)
        fa_hat = wa.T @ self.actuator_features(state.x_hat, u)
        fs_hat = ws.T @ self.sensor_features(state.x_hat, u)
        return fa_hat, fs_hat

    def rates(self, system, state: ObserverState, y, u, adapt=1.0) -> ObserverState:
        """The observer's vector field with $y$ and $u$ held; ``adapt`` (0 or 1) gates the
        last layers' rates.

        The two feature networks are evaluated first and the rest of the field apart from
        them: under `vmap` the networks' layers are matrix products over all runs, and the
        rest runs one run at a time in a loop compiled whole
        (`mirrorfdi._core.batching.looped_when_batched`), rather than as some sixty small
        kernels per RK4 stage over the batch. Measured on the case study's batch of 256
        (docs/benchmarks.md): a fifth faster in 2 chunks, the primal law 1.3 to 1.6 times."""
        phi_a = self.actuator_features(state.x_hat, u)
        phi_s = self.sensor_features(state.x_hat, u)
        adapt = jnp.asarray(adapt, dtype=phi_a.dtype)
        return _rates_given_features(self, system, state, phi_a, phi_s, y, u, adapt)

    def fastest_rate(self, system, state: ObserverState, u) -> Float[Array, ""]:
        r"""The sensor law's fastest rate (1/s), the stiffness that sets the step.

        Sensor channel $j$'s estimate $\hat f_{s,j} = w_j^T\phi_s$ moves at
        $\gamma_j\,\tilde\phi_j^T K_j^{-1}\tilde\phi_j\,(E^T r)_j/\nu$ ($\tilde\phi_j$
        the features its mask keeps, $\nu$ the normaliser), and $r$ falls by $E\hat f_s$,
        so the estimates feed back on themselves through $D\,E^TE$ with
        $D = \mathrm{diag}(\gamma_j\tilde\phi_j^T K_j^{-1}\tilde\phi_j/\nu)$; this is its
        Gershgorin bound $\max_j D_{jj}\sum_i |(E^TE)_{ji}|$. On the case study's Scenario
        B it is within 6 1/s of the spectral radius of the whole field's Jacobian, from 8
        to 800 1/s (docs/adaptation.md). The actuator law closes its loop through the
        state's integration, and adds no such first-order mode."""
        phi = self.sensor_features(state.x_hat, u)
        _, ws = self.weights(state)
        kept = jnp.broadcast_to(phi[:, None], ws.shape)
        if self.sensor_mask is not None:
            kept = self.sensor_mask * kept
        curvature = self.sensor_map.inverse_hessian_vector_product(ws, kept)
        d = self.gamma_s * jnp.sum(kept * curvature, axis=0)
        if self.normalisation is not None:
            d = d / (1.0 + jnp.sum(phi**2) / self.normalisation**2)
        ete = system.sensor_fault_matrix().T @ system.sensor_fault_matrix()
        return jnp.max(d * jnp.sum(jnp.abs(ete), axis=1))

    def step(self, system, state: ObserverState, t, y, u, dt) -> ObserverState:
        """RK4 steps over $[t, t + dt)$ with $y$ and $u$ held: ``substeps`` of them, or with
        a ``step_share`` as many as the sensor law's stiffness asks (at least ``substeps``,
        at most `MAX_STEPS`)."""
        return self.counted_step(system, state, t, y, u, dt)[0]

    def counted_step(self, system, state: ObserverState, t, y, u, dt):
        """`step`, and the number of RK4 steps it took, repeats included (an int array)."""
        # A step adapts when its midpoint is past the warm-up: a warm-up of whole samples
        # then ends on the same sample however a sample interval is split into steps.
        adapt = jnp.where(t + 0.5 * dt >= state.adapt_from, 1.0, 0.0)
        # traced once for all the calls below (the prediction and the RK4 stages)
        field = traced_once(lambda s_: self.rates(system, s_, y, u, adapt), t, state)

        def integrate(n):
            h = dt / n

            def one(i, s):
                return RK4().step(lambda _t, s_: field(s_), t + i * h, s, h)

            if isinstance(n, int) and n == 1:
                return one(0, state)
            return jax.lax.fori_loop(0, n, one, state)

        if self.step_share is None:
            return integrate(self.substeps), jnp.asarray(self.substeps)

        def steps_needed(s):
            # frozen last layers (the warm-up) add no fast mode; a non-finite state keeps
            # the floor, and the run's divergence check reports it
            n = jnp.ceil(adapt * dt * self.fastest_rate(system, s, u) / self.step_share)
            n = jnp.where(jnp.isfinite(n), n, self.substeps)
            return jnp.clip(n, self.substeps, MAX_STEPS).astype(int)

        needed = traced_once(steps_needed, t, state)

        def short(carry):
            taken, _, asked, _ = carry
            return asked > taken

        def again(carry):
            _, _, asked, total = carry
            s = integrate(asked)
            return asked, s, jnp.maximum(asked, needed(s)), total + asked

        # The start alone misses an interval that turns stiff within itself (a sensor fault
        # that starts moves inactive weights into the fast range in a fraction of it), so
        # the count also covers the Euler prediction of the interval's end.
        predicted = jax.tree.map(lambda a, b: a + dt * b, state, field(state))
        first = jnp.maximum(needed(state), needed(predicted))
        # nothing taken yet: the loop's first pass integrates with `first` (one traced copy
        # of the integration, not two)
        carry = (jnp.zeros_like(first), state, first, jnp.zeros_like(first))
        _, s, _, total = jax.lax.while_loop(short, again, carry)
        return s, total


@looped_when_batched
def _rates_given_features(observer, system, state, phi_a, phi_s, y, u, adapt) -> ObserverState:
    """`AdaptiveObserver.rates` at the features $\\phi_a$, $\\phi_s$ of ``state``."""
    wa, ws = observer.weights(state)
    fa_hat, fs_hat = wa.T @ phi_a, ws.T @ phi_s
    r = y - system.output(state.x_hat, fs_hat)
    correction = observer.gain @ r
    x_dot = system.dynamics(state.x_hat, u, fa_hat) + correction
    z = system.actuator_fault_map(state.x_hat).T @ (observer.metric @ correction)
    law = dual_rate if observer.dual else weight_rate
    wa_dot = law(
        observer.actuator_map,
        wa,
        phi_a,
        z,
        gamma=observer.gamma_a,
        sigma=observer.sigma_a,
        normalisation=observer.normalisation,
        mask=observer.actuator_mask,
    )
    ws_dot = law(
        observer.sensor_map,
        ws,
        phi_s,
        system.sensor_fault_matrix().T @ r,
        gamma=observer.gamma_s,
        sigma=observer.sigma_s,
        normalisation=observer.normalisation,
        mask=observer.sensor_mask,
    )
    return ObserverState(
        x_hat=x_dot, wa=adapt * wa_dot, ws=adapt * ws_dot, adapt_from=jnp.zeros(())
    )


def _is_zero(value) -> bool:
    """Whether ``value`` is a concrete 0 (a traced one is not checked)."""
    return not isinstance(value, jax.core.Tracer) and bool(np.all(np.asarray(value) == 0.0))


def _mask(name, mask):
    """A mask of 0 and 1 as floats (``None`` stays ``None``)."""
    if mask is None:
        return None
    values = np.asarray(mask, dtype=float)
    if values.ndim != 2 or not np.all((values == 0.0) | (values == 1.0)):
        raise ValueError(
            f"{name} must be a 2-d array of 0 and 1 (features x channels), got shape "
            f"{values.shape} with values {np.unique(values).tolist()[:6]}."
        )
    return float_array(mask)
