r"""Training the fault estimators (optax, mini-batches, early stopping on validation).

Targets are scaled per channel by their training std $s_k$, so losses are fractions of the
targets' variance (predicting zero scores about 1, more if the targets' mean is not zero).
Two modes:

- ``"regression"``: one last layer $W$ for all data, $\min \sum \|W^T\phi(z) - f\|^2$;
- ``"basis"``: every segment (``segment`` seconds of one run) fits its own last layer by
  ridge regression inside the loss,
  $W_b = (\Phi_b^T\Phi_b + \lambda L I)^{-1}\Phi_b^T F_b$, and the loss is the residual
  $\|\Phi_b W_b - F_b\|^2$: $\phi$ becomes a basis in which each fault, whatever its size,
  is a linear combination, which is what online adaptation of $W$ needs.
"""

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import ConfigurationError
from ._data import Dataset
from ._networks import FaultEstimator, LearnedFeatures

MODES = ("basis", "regression")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Network size, optimiser and stopping. ``segment`` (s) and ``ridge`` (lambda, relative
    to the segment length) are used by the ``"basis"`` mode only. ``passthrough``: indices of
    the inputs (x, u) that are also features as they are, divided by ``passthrough_scale``
    (default: their training std); ``learned_rms``: the RMS of each learned feature after
    whitening (`LearnedFeatures.whitened`)."""

    mode: str = "basis"
    hidden: int = 32
    n_learned: int = 12
    learning_rate: float = 3e-3
    batch_segments: int = 64
    max_steps: int = 3000
    eval_every: int = 100
    patience: int = 5
    segment: float = 5.0
    ridge: float = 1e-3
    passthrough: tuple[int, ...] = ()
    passthrough_scale: tuple[float, ...] | None = None
    learned_rms: float = 1.0
    seed: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigurationError(f"mode must be one of {MODES}, got {self.mode!r}.")
        if not self.learned_rms > 0:
            raise ConfigurationError(f"learned_rms must be positive, got {self.learned_rms}.")
        if self.passthrough_scale is not None and (
            len(self.passthrough_scale) != len(self.passthrough)
            or not all(c > 0 for c in self.passthrough_scale)
        ):
            raise ConfigurationError(
                f"passthrough_scale needs one positive scale per passthrough input "
                f"({len(self.passthrough)}), got {self.passthrough_scale}."
            )


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """The estimator, the target scale (per channel, the targets' units), the validation
    loss history ``[(step, loss)]`` (fractions of the target variance), the best step and
    the wall time (s)."""

    estimator: FaultEstimator
    target_scale: np.ndarray
    history: list
    best_step: int
    best_validation_loss: float
    wall_s: float


def _segments(z, f, samples):
    n_seg = z.shape[1] // samples
    cut = n_seg * samples
    z = z[:, :cut].reshape(-1, samples, z.shape[-1])
    f = f[:, :cut].reshape(-1, samples, f.shape[-1])
    return z, f


def _ridge_residual(phi, f, ridge):
    length = phi.shape[0]
    gram = phi.T @ phi + ridge * length * jnp.eye(phi.shape[1], dtype=phi.dtype)
    w = jnp.linalg.solve(gram, phi.T @ f)
    return jnp.mean((phi @ w - f) ** 2)


class _Model(eqx.Module):
    features: LearnedFeatures
    w: jax.Array
    n_state: int = eqx.field(static=True)

    def phi(self, z):
        flat = z.reshape(-1, z.shape[-1])
        out = jax.vmap(lambda v: self.features(v[: self.n_state], v[self.n_state :]))(flat)
        return out.reshape(*z.shape[:-1], -1)


def train_estimator(
    data: Dataset, target: str, config: TrainConfig = TrainConfig(), *, progress=None
) -> TrainResult:
    """Train the estimator of ``target`` (``"fa"`` or ``"fs"``) on ``data``'s training split,
    stopping on the validation split. ``progress(step, max_steps, validation_loss)`` is
    called at each evaluation."""
    if target not in ("fa", "fs"):
        raise ConfigurationError(f"target must be 'fa' or 'fs', got {target!r}.")
    start_time = time.perf_counter()
    train, val = data.splits["train"], data.splits["validation"]
    n_state = train["x_in"].shape[-1]

    def inputs(split):
        return np.concatenate([split["x_in"], split["u"]], axis=-1)

    z_train = inputs(train)
    flat = z_train.reshape(-1, z_train.shape[-1])
    mean, std = flat.mean(0), flat.std(0)
    std = np.where(std > 0, std, 1.0)
    scale = train[target].reshape(-1, train[target].shape[-1]).std(0)
    scale = np.where(scale > 0, scale, 1.0)
    sample_dt = float(data.t[1] - data.t[0])
    samples = max(int(round(config.segment / sample_dt)), 2)
    if config.mode == "regression":
        samples = min(samples, z_train.shape[1])
    zt, ft = _segments(z_train, train[target] / scale, samples)
    zv, fv = _segments(inputs(val), val[target] / scale, samples)
    if zt.shape[0] == 0:
        raise ConfigurationError("the training runs are shorter than one segment.")

    key = jax.random.key(config.seed)
    k_net, k_w, k_batch = jax.random.split(key, 3)
    features = LearnedFeatures(
        z_train.shape[-1],
        config.hidden,
        config.n_learned,
        input_mean=mean,
        input_std=std,
        key=k_net,
        passthrough=config.passthrough,
        passthrough_scale=config.passthrough_scale,
    )
    n_out = ft.shape[-1]
    w0 = 0.01 * jax.random.normal(k_w, (features.n_features, n_out))
    model = _Model(features=features, w=w0, n_state=n_state)

    def loss_fn(model, z, f):
        phi = model.phi(z)
        if config.mode == "basis":
            return jnp.mean(jax.vmap(lambda p, y: _ridge_residual(p, y, config.ridge))(phi, f))
        return jnp.mean((phi @ model.w - f) ** 2)

    # Only the MLP layers and the last layer are parameters. The input normalisation, the
    # passthrough scales and the output transform are fixed coordinates: left trainable,
    # Adam moves them too (an input "std" turned negative, the torques' scale drifted from
    # the configured 0.01 N m), and the metadata would no longer describe the network.
    trainable = jax.tree.map(lambda _: False, model)
    trainable = eqx.tree_at(
        lambda m: (m.features.layers, m.w),
        trainable,
        replace=(jax.tree.map(eqx.is_inexact_array, model.features.layers), True),
    )
    params, fixed = eqx.partition(model, trainable)
    import optax  # here: loading estimators, as a diagnosis does, needs no optimiser

    optimiser = optax.adam(config.learning_rate)
    opt_state = optimiser.init(params)

    @eqx.filter_jit
    def step(params, opt_state, z, f):
        loss, grads = eqx.filter_value_and_grad(lambda p: loss_fn(eqx.combine(p, fixed), z, f))(
            params
        )
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return eqx.apply_updates(params, updates), opt_state, loss

    @eqx.filter_jit
    def evaluate(model, z, f):
        return loss_fn(model, z, f)

    zt_j, ft_j, zv_j, fv_j = (jnp.asarray(a) for a in (zt, ft, zv, fv))
    v0 = float(evaluate(model, zv_j, fv_j))
    best = (v0, 0, model)
    history, bad = [(0, v0)], 0
    rng = np.random.default_rng(config.seed)
    for i in range(1, config.max_steps + 1):
        idx = rng.integers(0, zt.shape[0], size=min(config.batch_segments, zt.shape[0]))
        params, opt_state, _ = step(params, opt_state, zt_j[idx], ft_j[idx])
        model = eqx.combine(params, fixed)
        if i % config.eval_every == 0 or i == config.max_steps:
            v = float(evaluate(model, zv_j, fv_j))
            if not np.isfinite(v):
                raise ConfigurationError(
                    f"training diverged at step {i} (validation loss {v}); lower the learning rate."
                )
            history.append((i, v))
            if progress is not None:
                progress(i, config.max_steps, v)
            if not np.isfinite(best[0]) or v < best[0] * (1 - 1e-6):
                best, bad = (v, i, model), 0
            else:
                bad += 1
                if bad >= config.patience:
                    break
    v_best, step_best, model = best
    w_old = np.asarray(model.w)
    old_features = model.features
    phi_old = np.asarray(model.phi(zt_j)).reshape(-1, old_features.n_features)
    model = eqx.tree_at(
        lambda m: m.features, model, old_features.whitened(jnp.asarray(phi_old), config.learned_rms)
    )
    if config.mode == "basis":
        # the last layer in hindsight over all training data: a reference fit, not a prior
        phi = np.asarray(model.phi(zt_j)).reshape(-1, model.features.n_features)
        f = np.asarray(ft).reshape(-1, n_out)
        gram = phi.T @ phi + config.ridge * len(phi) * np.eye(phi.shape[1])
        w = np.linalg.solve(gram, phi.T @ f)
    else:
        # the same predictions in the whitened coordinates: least squares of old on new
        phi = np.asarray(model.phi(zt_j)).reshape(-1, model.features.n_features)
        w = np.linalg.lstsq(phi, phi_old @ w_old, rcond=None)[0]
    estimator = FaultEstimator(features=model.features, w=jnp.asarray(w * scale[None, :]))
    return TrainResult(
        estimator=estimator,
        target_scale=scale,
        history=history,
        best_step=step_best,
        best_validation_loss=v_best,
        wall_s=time.perf_counter() - start_time,
    )


def train_estimators(
    data: Dataset, configs: dict[str, TrainConfig], *, progress=None
) -> tuple[dict[str, TrainResult], dict]:
    """Both estimators, ``"fa"`` and ``"fs"``, each with its config, on ``data``; and the
    metadata every training writes (mode, prior, configs, losses, best steps, wall times).
    ``progress(target, step, max_steps, validation_loss)`` is called at each evaluation."""
    results = {
        target: train_estimator(
            data,
            target,
            configs[target],
            progress=None if progress is None else (lambda s, n, v, t=target: progress(t, s, n, v)),
        )
        for target in ("fa", "fs")
    }
    mode = configs["fa"].mode
    info = {
        "mode": mode,
        "prior": mode == "regression",
        "training": {t: dataclasses.asdict(c) for t, c in configs.items()},
        "validation_loss": {t: r.best_validation_loss for t, r in results.items()},
        "best_step": {t: r.best_step for t, r in results.items()},
        "training_wall_s": {t: r.wall_s for t, r in results.items()},
    }
    return results, info
