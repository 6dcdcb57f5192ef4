"""Offline learning: data, training, artefacts."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import LinearSystem
from mirrorfdi import ConfigurationError
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.learning import (
    DatasetSpec,
    generate_dataset,
    load_estimators,
    load_or_generate,
    save_estimators,
    train_estimator,
)

SYSTEM = sc.Spacecraft()
TINY = DatasetSpec(
    n_train=12,
    n_validation=4,
    n_test=4,
    horizon=20.0,
    sample_every=50,
    measurement_noise=(1e-4,),
    state_perturbation=(2e-3,),
    seed=3,
    distribution=sc.fault_distribution(),
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "tiny.npz"
    return path, load_or_generate(
        path, SYSTEM, sc.AttitudePD(SYSTEM), sc.initial_state(SYSTEM), TINY, chunk=8
    )


def test_dataset_is_seeded_and_reused(tiny):
    path, data = tiny
    shapes = {k: v.shape for k, v in data.splits["train"].items()}
    assert shapes == {
        "x": (12, 401, 6),
        "x_in": (12, 401, 6),
        "u": (12, 401, 4),
        "fa": (12, 401, 4),
        "fs": (12, 401, 3),
    }
    # the network input is the state plus the stated perturbation (2 mrad, mrad/s)
    dx = data.splits["train"]["x_in"] - data.splits["train"]["x"]
    assert 1.9e-3 < dx.std() < 2.1e-3
    # faults occur, on several channels
    assert (np.abs(data.splits["train"]["fa"]).max(axis=(1)) > 0).sum() >= 3
    stamp = path.stat().st_mtime_ns
    again = load_or_generate(path, SYSTEM, None, None, TINY)  # reused: nothing simulated
    assert path.stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(again.splits["test"]["fs"], data.splits["test"]["fs"])
    # regenerated from the seed, in chunks of 7 runs instead of 8 (other chunks on other
    # threads): bit for bit
    fresh = generate_dataset(SYSTEM, sc.AttitudePD(SYSTEM), sc.initial_state(SYSTEM), TINY, chunk=7)
    for split in ("train", "validation", "test"):
        for k, v in data.splits[split].items():
            np.testing.assert_array_equal(fresh.splits[split][k], v)
    # a spec that does not fit the system is refused before anything is simulated
    with pytest.raises(ConfigurationError, match="measurement_noise needs 1 or 6 values, got 2"):
        generate_dataset(SYSTEM, None, None, DatasetSpec(measurement_noise=(1.0, 2.0)))


@pytest.fixture(scope="module")
def trained(tiny):
    _, data = tiny
    # the case study's settings (the actuator net passes the torques through), shortened
    _, configs = sc.training_setup(quick=True)
    short = dict(max_steps=300, eval_every=50, patience=100)
    return data, {
        t: train_estimator(data, t, dataclasses.replace(c, **short)) for t, c in configs.items()
    }


def test_quick_training_lowers_the_validation_loss(trained):
    _, results = trained
    for target, r in results.items():
        first = r.history[0][1]
        # a fraction of the targets' variance: the per-segment fit explains all but a few %
        assert r.best_validation_loss < 0.1, (target, r.history)
        assert r.best_validation_loss < 0.8 * first, (target, r.history)


def test_training_moves_the_network_not_its_coordinates(trained):
    """The input normalisation and the passthrough scales are what the metadata says: the
    optimiser trains the MLP and the last layer only (they once drifted under Adam)."""
    data, results = trained
    split = data.splits["train"]
    z = np.concatenate([split["x_in"], split["u"]], axis=-1).reshape(-1, 10)
    for target, r in results.items():
        f = r.estimator.features
        # the same float64 reductions as in training: equal to rounding
        np.testing.assert_allclose(f.input_mean, z.mean(0), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(f.input_std, z.std(0), rtol=1e-12)
        assert (np.asarray(f.input_std) > 0).all(), target
    np.testing.assert_array_equal(
        results["fa"].estimator.features.passthrough_scale, [sc.INPUT_SCALE] * 4
    )


def test_save_and_load_round_trip(trained, tmp_path):
    data, results = trained
    a, s = results["fa"].estimator, results["fs"].estimator
    save_estimators(tmp_path, SYSTEM, a, s, {"mode": "basis", "prior": False})
    a2, s2, meta = load_estimators(tmp_path, SYSTEM)
    x, u = data.splits["test"]["x_in"][0], data.splits["test"]["u"][0]
    for before, after in ((a, a2), (s, s2)):
        np.testing.assert_array_equal(jax.vmap(before)(x, u), jax.vmap(after)(x, u))
        np.testing.assert_array_equal(
            jax.vmap(before.features)(x, u), jax.vmap(after.features)(x, u)
        )
    assert meta["system"]["name"] == "Spacecraft" and meta["mode"] == "basis"
    assert meta["networks"]["actuator"]["n_features"] == a.features.n_features == 4 + 12 + 1
    assert meta["networks"]["actuator"]["passthrough"] == [6, 7, 8, 9]
    assert set(meta["versions"]) >= {"jax", "equinox", "optax", "mirrorfdi"}
    # mismatched systems are refused before anything is read
    with pytest.raises(ConfigurationError, match="n_states: trained 6, this system 10"):
        load_estimators(tmp_path, sc.Spacecraft(wheel_momentum=True))
    other = LinearSystem(np.eye(6), np.zeros((6, 4)), np.eye(6), np.zeros((6, 3)))
    with pytest.raises(ConfigurationError, match="name: trained 'Spacecraft'"):
        load_estimators(tmp_path, other)
    with pytest.raises(ConfigurationError, match="no trained estimators"):
        load_estimators(tmp_path / "nowhere", SYSTEM)
    meta_path = tmp_path / "metadata.json"
    bad = json.loads(meta_path.read_text())
    bad["networks"]["sensor"]["n_outputs"] = 2
    meta_path.write_text(json.dumps(bad))
    with pytest.raises(ConfigurationError, match="sensor network"):
        load_estimators(tmp_path, SYSTEM)


def test_a_batch_runs_each_layer_of_the_shipped_networks_as_one_matrix_product():
    """Under `vmap` every layer of a learned feature map, and its output transform, is one
    matrix product with the runs as a free dimension (the shared weights unbatched), not a
    batch of per-run products: the layout that lets a batch amortise the layers
    (docs/benchmarks.md). Read from the compiled program; the batched features equal the
    runs' own to rounding."""
    import re

    from mirrorfdi.casestudies.spacecraft._observer import TRAINED_DIR

    runs = 8
    rng = np.random.default_rng(0)
    x, u = rng.normal(0.0, 1e-2, (runs, 6)), rng.normal(0.0, 0.02, (runs, 4))
    for estimator in load_estimators(TRAINED_DIR, SYSTEM)[:2]:
        features = estimator.features
        batched = jax.jit(jax.vmap(features))
        hlo = batched.lower(x, u).compile().as_text()
        dots = re.findall(r"= f64\[([\d,]*)\]\S* dot\([^)]*\)([^\n]*)", hlo)
        assert len(dots) == len(features.layers) + 1, hlo
        for shape, attributes in dots:
            dims = [int(d) for d in shape.split(",")]
            assert len(dims) == 2 and runs in dims, shape
            assert "batch_dims" not in attributes, attributes
        one_by_one = np.stack([features(x[i], u[i]) for i in range(runs)])
        np.testing.assert_allclose(batched(x, u), one_by_one, rtol=1e-13, atol=1e-15)


def test_whitening_keeps_the_span_and_the_passthrough_and_whitens_the_rest():
    from mirrorfdi.learning import LearnedFeatures

    key = jax.random.key(1)
    scale = np.array([0.5, 2.0])
    features = LearnedFeatures(
        10,
        16,
        6,
        input_mean=np.zeros(10),
        input_std=np.ones(10),
        key=key,
        passthrough=(7, 8),
        passthrough_scale=scale,
    )
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(500, 6)), rng.normal(1.0, 1.0, size=(500, 4))
    phi = jax.vmap(features)(x, u)
    white = features.whitened(phi)
    phi_w = np.asarray(jax.vmap(white)(x, u))
    # the passed-through inputs stay v_i / c_i, uncentred (independent: the raw inputs)
    np.testing.assert_allclose(phi_w[:, :2], u[:, 1:3] / scale, rtol=1e-12)
    learned = phi_w[:, 2:-1]
    # learned features: orthogonal to (passthrough, 1), identity covariance (to rounding)
    np.testing.assert_allclose(learned.T @ phi_w[:, :2] / len(x), 0, atol=1e-10)
    np.testing.assert_allclose(learned.mean(0), 0, atol=1e-10)
    np.testing.assert_allclose(np.cov(learned, rowvar=False), np.eye(6), atol=1e-6)
    # the same span: any target's least-squares fit is unchanged
    target = rng.normal(size=(500, 3))
    fit = phi @ np.linalg.lstsq(phi, target, rcond=None)[0]
    fit_w = phi_w @ np.linalg.lstsq(phi_w, target, rcond=None)[0]
    np.testing.assert_allclose(fit_w, fit, atol=1e-9)
    assert white.n_features == features.n_features == 2 + 6 + 1
    # at learned_rms 0.5: the same, with the learned covariance 0.25 I
    half = np.asarray(jax.vmap(features.whitened(phi, 0.5))(x, u))
    np.testing.assert_allclose(half[:, :2], phi_w[:, :2], rtol=1e-12)
    np.testing.assert_allclose(np.cov(half[:, 2:-1], rowvar=False), 0.25 * np.eye(6), atol=1e-6)
    # bad settings are refused, naming what was expected
    with pytest.raises(ConfigurationError, match=r"passthrough indices must lie in \[0, 10\)"):
        LearnedFeatures(
            10, 4, 2, input_mean=np.zeros(10), input_std=np.ones(10), key=key, passthrough=(10,)
        )
    with pytest.raises(ConfigurationError, match="passthrough_scale needs 2 values, got 3"):
        LearnedFeatures(
            10,
            4,
            2,
            input_mean=np.zeros(10),
            input_std=np.ones(10),
            key=key,
            passthrough=(7, 8),
            passthrough_scale=(1.0, 1.0, 1.0),
        )
    from mirrorfdi.learning import TrainConfig

    with pytest.raises(ConfigurationError, match="learned_rms must be positive, got 0"):
        TrainConfig(learned_rms=0)
    with pytest.raises(ConfigurationError, match="one positive scale per passthrough input"):
        TrainConfig(passthrough=(6, 7), passthrough_scale=(0.01,))
    # whitening twice changes nothing more
    again = np.asarray(jax.vmap(white.whitened(jnp.asarray(phi_w)))(x, u))
    np.testing.assert_allclose(again, phi_w, atol=1e-9)


@pytest.mark.parametrize(
    "runs", [pytest.param(8, marks=pytest.mark.early), pytest.param(32, marks=pytest.mark.slow)]
)
def test_shipped_learned_features_against_the_fixed_ones_on_held_out_scenarios(runs):
    # Random scenarios the networks never saw (seed 99), 60 s, noise 1e-4, MD law, the
    # observer settings chosen on other scenarios (seed 7). Measured on 32: actuator-fault RMSE
    # 1.022e-3 learned vs 1.028e-3 N m fixed (a tie run by run: learned better on 18 of 32,
    # per-run median ratio 0.99; both feature maps contain the exact basis (u / u_s, b));
    # sensor-fault RMSE 0.105 vs 0.108 mrad (per-run ratio learned / fixed 0.954 +- 0.010,
    # geometric mean +- standard error). So the actuator features are held to "at least as accurate"
    # on the pooled RMSE, and the sensor features, which do little more than the constant
    # feature once the observer's start transient is not learned (docs/learning.md), to
    # within 5 %. The default suite's 8 runs (the first 8 of the 32) tell the same:
    # 1.0164e-3 vs 1.0181e-3 N m (learned better on 4 of 8), sensor ratio 0.954 +- 0.011.
    import learned_vs_fixed

    from mirrorfdi.systems import sample_scenarios

    scenarios = sample_scenarios(99, runs, 4, 3, sc.HORIZON, sc.fault_distribution())
    fixed = learned_vs_fixed.evaluate(sc.observer(SYSTEM, "md", "fixed"), scenarios, runs)
    learned = learned_vs_fixed.evaluate(sc.observer(SYSTEM, "md", "learned"), scenarios, runs)
    assert learned["fa_rmse_N_m"] <= fixed["fa_rmse_N_m"]
    assert learned["fs_rmse_rad"] <= 1.05 * fixed["fs_rmse_rad"]
