r"""Principal-angle isolability at an operating point and along a trajectory (paper Section 3).

Channel $i$ (actuator $F_{a,i}$ or sensor $E_{s,j}$) is isolable at $x^*$ iff its signature
subspace meets its residue subspace only in $\{0\}$, i.e. iff $\theta_{\min} > $ tol. Residue
of actuator $i$: $\Pi_i$ = all other actuator signatures + all sensor signatures; of sensor
$j$: $\Sigma_j$ = all actuator signatures + the other sensor signatures. The
``"decoupled"`` variant adds $\operatorname{Im} C_R$ (a residual generator does not know the
state); ``"paper"`` is the default.
"""

import dataclasses
import json
import math
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._core.errors import ShapeError
from .._core.types import Input, State
from ..systems import AbstractControlAffineSystem, validate_system
from ._lie import output_jacobians
from ._subspaces import RANK_RTOL, angle_to_span, orthonormal_basis

Variant = Literal["paper", "decoupled"]
VARIANTS = ("paper", "decoupled")
#: Default angle below which a channel counts as not isolable (rad).
ISOLABILITY_TOL = 1e-6


class PointIsolability(eqx.Module):
    """The analysis at one operating point (or, batched, at every sample of a trajectory).

    - ``angles`` (q,): $\\theta_{\\min}$ of each channel to its residue (rad), actuators first;
      NaN where the signature is zero at this order;
    - ``pairwise`` (q, q): $\\theta_{\\min}$ between channel $i$ and channel $j$ alone (plus
      $\\operatorname{Im} C_R$ in the decoupled variant); NaN on the diagonal;
    - ``defined`` (q,): whether the channel's signature is non-zero;
    - ``rank_c``, ``rank_actuators``, ``rank_all``: ranks of $C_R$, of $[F_a]$, of $[F_a, E_s]$.
    """

    angles: Float[Array, "*n q"]
    pairwise: Float[Array, "*n q q"]
    defined: Bool[Array, "*n q"]
    rank_c: Int[Array, "*n"]
    rank_actuators: Int[Array, "*n"]
    rank_all: Int[Array, "*n"]

    def isolable(self, tol: float = ISOLABILITY_TOL) -> Bool[Array, "*n q"]:
        r"""The theorem check: channel isolable iff its signature is defined and
        $\theta_{\min} > $ ``tol`` (rad); $\theta_{\min} = 0$ means not isolable."""
        return self.defined & (jnp.nan_to_num(self.angles, nan=0.0) > tol)


def _scale_rows(mat, order_scale, p):
    if order_scale is None:
        return mat
    return mat * jnp.repeat(jnp.asarray(order_scale, dtype=mat.dtype), p)[:, None]


def isolability_at(
    system: AbstractControlAffineSystem,
    x: State,
    u: Input,
    *,
    order: int,
    variant: Variant = "paper",
    input_derivatives=None,
    order_scale=None,
    rtol: float = RANK_RTOL,
) -> PointIsolability:
    """The isolability analysis at $(x^*, u^*)$ with the output map of order ``order``.

    ``order_scale`` (order + 1,) multiplies the rows of derivative order $k$ (default: none,
    SI units). Ranks use ``atol = rtol *`` the largest column norm of $[C_R, F_a, E_s]$.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}.")
    c, fa, es = output_jacobians(system, x, u, order=order, input_derivatives=input_derivatives)
    p = system.n_outputs
    c, fa, es = (_scale_rows(m, order_scale, p) for m in (c, fa, es))
    sig = jnp.concatenate([fa, es], axis=1)  # (m, q), one column per channel
    q = sig.shape[1]
    everything = jnp.concatenate([c, sig], axis=1)
    atol = rtol * jnp.max(jnp.linalg.norm(everything, axis=0))
    extra = c if variant == "decoupled" else jnp.zeros((c.shape[0], 0), dtype=c.dtype)

    eye = jnp.eye(q, dtype=bool)

    def to_residue(i):
        basis, rank = orthonormal_basis(
            jnp.concatenate([jnp.where(eye[i][None, :], 0.0, sig), extra], axis=1), atol
        )
        return angle_to_span(sig[:, i], basis, rank, atol)

    def pair(i, j):
        basis, rank = orthonormal_basis(jnp.concatenate([sig[:, j][:, None], extra], axis=1), atol)
        return angle_to_span(sig[:, i], basis, rank, atol)

    idx = jnp.arange(q)
    angles = jax.vmap(to_residue)(idx)
    pairwise = jax.vmap(lambda i: jax.vmap(lambda j: pair(i, j))(idx))(idx)
    pairwise = jnp.where(eye, jnp.nan, pairwise)
    defined = jnp.linalg.norm(sig, axis=0) > atol
    return PointIsolability(
        angles=angles,
        pairwise=pairwise,
        defined=defined,
        rank_c=orthonormal_basis(c, atol)[1],
        rank_actuators=orthonormal_basis(fa, atol)[1],
        rank_all=orthonormal_basis(sig, atol)[1],
    )


@dataclasses.dataclass(frozen=True)
class IsolabilityReport:
    """The analysis along a fault-free trajectory, with its statistics and JSON export.

    Angles are in rad; ``channel_names`` are ``a1..`` for actuator and ``s1..`` for sensor
    channels; ``labels`` are the system's names for them.
    """

    t: np.ndarray
    angles: np.ndarray
    pairwise: np.ndarray
    defined: np.ndarray
    rank_c: np.ndarray
    rank_actuators: np.ndarray
    rank_all: np.ndarray
    channel_names: tuple[str, ...]
    labels: tuple[str, ...]
    order: int
    variant: str
    tol: float

    @property
    def n_actuator_channels(self) -> int:
        return sum(1 for name in self.channel_names if name.startswith("a"))

    def channel_summary(self, quantiles=(0.05, 0.25, 0.75, 0.95)) -> dict:
        """Per channel: min / median / max angle (deg), quantiles, fraction of time isolable;
        ``{"defined": False}`` for a channel whose signature is zero at every sample."""
        out = {}
        for k, name in enumerate(self.channel_names):
            a = self.angles[:, k]
            if not self.defined[:, k].any():
                out[name] = {"label": self.labels[k], "defined": False}
                continue
            deg = np.degrees(np.where(self.defined[:, k], a, 0.0))
            out[name] = {
                "label": self.labels[k],
                "defined": True,
                "min_deg": float(deg.min()),
                "median_deg": float(np.median(deg)),
                "max_deg": float(deg.max()),
                "quantiles_deg": {
                    f"q{round(100 * q):02d}": float(np.quantile(deg, q)) for q in quantiles
                },
                "frac_isolable": float(np.mean(self.defined[:, k] & (a > self.tol))),
            }
        return out

    def isolability_matrix(
        self, threshold: float | None = None, quantile: float = 0.0
    ) -> np.ndarray:
        """Binary structure matrix: entry (i, j) is 1 when channel i is told apart from channel j
        (pairwise angle's ``quantile`` over time above ``threshold``, default ``tol``); the
        diagonal is 1 for a defined channel."""
        threshold = self.tol if threshold is None else threshold
        # NaN (diagonal, undefined channel) counts as "not told apart".
        low = np.quantile(np.where(np.isnan(self.pairwise), -1.0, self.pairwise), quantile, axis=0)
        matrix = (low > threshold).astype(int)
        np.fill_diagonal(matrix, self.defined.any(0).astype(int))
        return matrix

    def to_json(self) -> dict:
        ranks = {
            name: {"min": int(v.min()), "max": int(v.max())}
            for name, v in (
                ("C_R", self.rank_c),
                ("actuators", self.rank_actuators),
                ("all", self.rank_all),
            )
        }
        return {
            "order": self.order,
            "variant": self.variant,
            "tolerance_rad": self.tol,
            "n_samples": int(self.t.size),
            "t_range_s": [float(self.t[0]), float(self.t[-1])],
            "channels": self.channel_summary(),
            "ranks": ranks,
            "isolability_matrix": {
                "channels": list(self.channel_names),
                "matrix": self.isolability_matrix().tolist(),
            },
        }

    def markdown(self) -> str:
        """The per-channel table, as Markdown."""
        lines = [
            f"Isolability, order R = {self.order}, {self.variant} variant, "
            f"{self.t.size} samples, tolerance {self.tol:g} rad.",
            "",
            "| channel | | min (deg) | median (deg) | max (deg) | isolable (fraction of time) |",
            "| --- | --- | ---: | ---: | ---: | ---: |",
        ]
        for name, s in self.channel_summary().items():
            if not s["defined"]:
                lines.append(f"| {name} | {s['label']} | not defined at this order | | | |")
            else:
                lines.append(
                    f"| {name} | {s['label']} | {s['min_deg']:.3g} | {s['median_deg']:.3g} | "
                    f"{s['max_deg']:.3g} | {s['frac_isolable']:.3f} |"
                )
        r = self.to_json()["ranks"]
        lines += [
            "",
            f"Ranks (min-max over samples): C_R {r['C_R']['min']}-{r['C_R']['max']}, actuator "
            f"signatures {r['actuators']['min']}-{r['actuators']['max']}, all signatures "
            f"{r['all']['min']}-{r['all']['max']}.",
        ]
        return "\n".join(lines) + "\n"

    def write_json(self, path) -> None:
        with open(path, "w") as f:
            json.dump(self.to_json(), f, indent=2)
            f.write("\n")


def isolability_along(
    system: AbstractControlAffineSystem,
    t,
    xs: Float[Array, "N n_states"],
    us: Float[Array, "N n_inputs"],
    *,
    order: int,
    variant: Variant = "paper",
    input_derivatives=None,
    order_scale=None,
    tol: float = ISOLABILITY_TOL,
    rtol: float = RANK_RTOL,
) -> IsolabilityReport:
    """`isolability_at` at every sample of a fault-free trajectory, vectorised with `vmap`.

    ``input_derivatives`` (optional) has shape (N, r, n_inputs).
    """
    validate_system(system)
    xs, us = jnp.asarray(xs, dtype=float), jnp.asarray(us, dtype=float)
    n_samples = xs.shape[0]
    if xs.shape != (n_samples, system.n_states) or us.shape != (n_samples, system.n_inputs):
        raise ShapeError(
            f"xs and us must have shapes (N, {system.n_states}) and (N, {system.n_inputs}), got "
            f"{xs.shape} and {us.shape}."
        )
    result = _along(system, xs, us, input_derivatives, order_scale, rtol, order, variant)
    qa = system.n_actuator_faults
    names = tuple(f"a{i + 1}" for i in range(qa)) + tuple(
        f"s{j + 1}" for j in range(system.n_sensor_faults)
    )
    labels = system.actuator_fault_names + system.sensor_fault_names
    return IsolabilityReport(
        t=np.asarray(t, dtype=float),
        angles=np.asarray(result.angles),
        pairwise=np.asarray(result.pairwise),
        defined=np.asarray(result.defined),
        rank_c=np.asarray(result.rank_c),
        rank_actuators=np.asarray(result.rank_actuators),
        rank_all=np.asarray(result.rank_all),
        channel_names=names,
        labels=labels,
        order=order,
        variant=variant,
        tol=tol,
    )


@eqx.filter_jit
def _along(system, xs, us, input_derivatives, order_scale, rtol, order, variant):
    # order, variant and rtol are Python values, hence static: one compilation per choice,
    # reused by every later call on a system of the same structure.
    def one(x, u, ud):
        return isolability_at(
            system,
            x,
            u,
            order=order,
            variant=variant,
            input_derivatives=ud,
            order_scale=order_scale,
            rtol=rtol,
        )

    if input_derivatives is None:
        return jax.vmap(lambda x, u: one(x, u, None))(xs, us)
    return jax.vmap(one)(xs, us, input_derivatives)


def robust_lower_bound(report: IsolabilityReport, quantile: float = 0.0) -> np.ndarray:
    """Per channel, the ``quantile`` over time of its angle (0 = the minimum), in rad; 0 for a
    channel whose signature is never defined."""
    a = np.where(report.defined, report.angles, 0.0)
    return np.quantile(a, quantile, axis=0)


def mirror_map_weights(theta_low, *, kappa: float = 1.0, s_floor: float = 1e-3) -> np.ndarray:
    r"""Mirror-map weights $\xi$ from lower bounds on the channels' angles (rad).

    $\xi_i = \max(\sin\theta_{low,i}, s_{floor})^{-\kappa}$, normalised so $\min \xi = 1$: a
    monotone decreasing map, so a poorly isolable channel (small angle) gets a large weight,
    hence a stiffer geometry and smaller steps. ``s_floor`` caps the weight of channels that
    are never isolable at $s_{floor}^{-\kappa}$ times the best one's.
    """
    theta_low = np.asarray(theta_low, dtype=float)
    if kappa < 0 or not 0 < s_floor <= 1:
        raise ValueError(f"need kappa >= 0 and 0 < s_floor <= 1, got {kappa} and {s_floor}.")
    xi = np.maximum(np.sin(np.clip(theta_low, 0.0, math.pi / 2)), s_floor) ** (-kappa)
    return xi / xi.min()
