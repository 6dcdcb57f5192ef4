r"""Monte-Carlo campaign on the spacecraft: random faults, noise and model mismatch.

Each run draws, from the campaign seed and its run id only, a fault scenario from the
foundation sampler (`fault_distribution`: losses of effectiveness as steps, ramps or
intermittent, torque biases, sensor biases, drifts and sinusoids, several at once), the
measurement noise, and with ``mismatch`` a plant that differs from every observer's model:
inertia off by up to 10 % per axis, each wheel axis tilted by up to 1 deg in a random
direction, and the wheels' angular momentum present (n = 10) where the models have none.
The controller allocates with the nominal axes, as it would on board. Every method observes
the same run. Fault-free calibration runs come first; each method's thresholds follow from
their stored peaks (`mirrorfdi.diagnosis.thresholds_of`), so a resumed campaign decides
exactly as an uninterrupted one.
"""

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pyarrow as pa

from ..._core.errors import DivergenceError
from ._reproduce import (
    DECISIONS,
    ETA_SETTINGS,
    KALMAN,
    METHODS,
    NOISE_STD,
    SAVE_EVERY,
    SETTINGS,
    channels,
    decide,
    method_observer,
    threshold_floor,
)

#: Metrics of a fault run, with their label and display scale, in summary order.
RUN_METRICS = [
    ("fa_rmse", "actuator fault RMSE (mN m)", 1e3),
    ("fs_rmse", "sensor fault RMSE (mrad)", 1e3),
    ("eta_error", "mean |eta_hat - eta| under loss", 1.0),
    ("eta_time_to_band_s", "time to the 0.05 eta band (s)", 1.0),
    ("leak_rms", "healthy-wheel leakage RMS (mN m)", 1e3),
    ("leak_peak", "healthy-wheel leakage peak (mN m)", 1e3),
    ("detection_delay_s", "largest detection delay (s)", 1.0),
    ("false_alarms", "false alarms per run", 1.0),
    ("missed", "missed fault windows per run", 1.0),
]


def mismatched_plant(key, mismatch: bool):
    """The simulated spacecraft of one run, and what was drawn."""
    from . import INERTIA_DIAG, Spacecraft, wheel_axes

    if not mismatch:
        return Spacecraft(), {"inertia_scale": [1.0, 1.0, 1.0], "axis_tilt_deg": [0.0] * 4}
    k_inertia, k_dir, k_angle = jax.random.split(key, 3)
    scale = jax.random.uniform(k_inertia, (3,), minval=0.9, maxval=1.1)
    axes = wheel_axes()
    v = jax.random.normal(k_dir, (3, 4))
    v = v - axes * jnp.sum(v * axes, axis=0, keepdims=True)  # perpendicular to each axis
    v = v / jnp.linalg.norm(v, axis=0, keepdims=True)
    tilt = jax.random.uniform(k_angle, (4,), minval=0.0, maxval=math.radians(1.0))
    tilted = jnp.cos(tilt)[None, :] * axes + jnp.sin(tilt)[None, :] * v
    # the drawn inertia is the body's without the wheels' spin inertia (wheels_in_inertia
    # False), the convention of the campaigns run before the wheel model was made exact
    plant = Spacecraft(
        inertia=jnp.diag(jnp.asarray(INERTIA_DIAG) * scale),
        axes=tilted,
        wheel_momentum=True,
        wheels_in_inertia=False,
    )
    return plant, {
        "inertia_scale": np.asarray(scale).tolist(),
        "axis_tilt_deg": np.degrees(np.asarray(tilt)).tolist(),
    }


def _scenario(key, kind: str, horizon: float):
    from ...systems import FaultScenario, sample_scenario
    from . import fault_distribution

    if kind == "calibration":
        return FaultScenario.healthy(4, 3)
    return sample_scenario(key, 4, 3, horizon, fault_distribution())


#: Every row has every column (None where it does not apply), with one schema for all chunks.
_TEXT = ["kind", "method", "error", "inertia_scale", "axis_tilt_deg"]
_COUNTS = ["run", "n_loss", "n_actuator_faults", "n_sensor_faults", "faults", "detected"]
_COUNTS += ["eta_band_never", "missed", "false_alarms"]
_REALS = ["wall_s"] + [k for k, _, _ in RUN_METRICS if k not in ("missed", "false_alarms")]
COLUMNS = _TEXT[:2] + ["diverged"] + _TEXT[2:] + _COUNTS + _REALS


def peak_columns(channel_names) -> list[tuple[str, pa.DataType]]:
    """Per channel: ``peak`` (calibration runs: the dwell-held statistic's peak), and for
    fault runs ``window_peaks`` (its peak over each fault window), ``healthy_peak`` and
    ``healthy_s`` (its peak over the rest of the armed run, and how long that is), from
    which the operating curve follows at any threshold (`mirrorfdi.decisions.window_peaks`)."""
    out = []
    for n in channel_names:
        out += [(f"peak {n}", pa.float64()), (f"window_peaks {n}", pa.list_(pa.float64()))]
        out += [(f"healthy_peak {n}", pa.float64()), (f"healthy_s {n}", pa.float64())]
    return out


def schema(channel_names) -> pa.Schema:
    """The Parquet schema of a campaign's rows."""
    types = {c: pa.string() for c in _TEXT} | {c: pa.int64() for c in _COUNTS}
    types |= {c: pa.float64() for c in _REALS} | {"diverged": pa.bool_()}
    fields = [(c, types[c]) for c in COLUMNS]
    return pa.schema(fields + peak_columns(channel_names))


class CampaignRunner:
    """Simulates the runs of one campaign; observers are built and compiled once."""

    def __init__(self, settings: dict, trained: Path | None = None):
        from . import AttitudePD, Spacecraft

        self.settings = settings
        self.model = Spacecraft()  # every observer's model
        self.controller = AttitudePD(self.model)
        self.observers = {m: method_observer(self.model, m, trained) for m in settings["methods"]}

    def rows(self, run_id: int, kind: str, thresholds: dict | None = None) -> list[dict]:
        """One row per method for run ``run_id`` of ``kind`` ("calibration" or "fault")."""
        from ...decisions import effectiveness, fdi_statistics
        from ...diagnosis import peaks_of
        from ...observers import WithModel, from_trajectory
        from ...simulation import simulate
        from . import initial_state, measurement_noise

        s = self.settings
        key = jax.random.fold_in(jax.random.key(s["seed"]), (kind == "fault") * 10**6 + run_id)
        k_scenario, k_plant, k_noise = jax.random.split(key, 3)
        horizon, dt = s["horizon_s"], s["dt_s"]
        scenario = _scenario(k_scenario, kind, horizon)
        plant, drawn = mismatched_plant(k_plant, s["mismatch"])
        noise = measurement_noise(s["noise_std"], s["noise_std"], system=plant)
        names, _ = channels(self.model)
        base = dict.fromkeys(COLUMNS + [c for c, _ in peak_columns(names)])
        base.update(run=run_id, kind=kind, **{k: str(v) for k, v in drawn.items()})
        out = []
        for method, observer in self.observers.items():
            row = dict(base, method=method, diverged=False)
            start = time.perf_counter()
            obs = WithModel(observer=observer, model=self.model)
            traj = simulate(
                plant,
                self.controller,
                scenario,
                initial_state(plant, self.controller.reference),
                dt=dt,
                n_steps=round(horizon / dt),
                noise=noise,
                key=k_noise,
                observer=obs,
                save_every=SAVE_EVERY,
            )
            try:
                traj.raise_if_diverged()
                run = from_trajectory(self.model, obs, traj).raise_if_diverged()
            except DivergenceError as err:
                out.append(dict(row, diverged=True, error=str(err)))
                continue
            a = run.arrays()
            eta_hat = effectiveness(a["t"], np.asarray(run.u), a["fa_hat"], **ETA_SETTINGS)
            truth = {k: np.asarray(getattr(traj, k)) for k in ("eta", "fa", "fs")}
            stat = fdi_statistics(eta_hat, a["fs_hat"])
            if not np.isfinite(stat).all():
                out.append(dict(row, diverged=True, error="non-finite estimates"))
                continue
            if kind == "calibration":
                peaks = peaks_of(a["t"], stat, SETTINGS)
                row.update({f"peak {n}": float(p) for n, p in zip(names, peaks)})
            else:
                row.update(
                    _fault_metrics(a, eta_hat, truth, thresholds[method], scenario, self.model)
                )
            row["wall_s"] = time.perf_counter() - start
            out.append(row)
        return out


_RUNNERS: dict = {}


class ChunkTask:
    """The rows of a chunk of runs of one ``kind``: picklable, so that any executor (a
    process on this machine, a Ray worker on another) can run it. Each process builds its
    `CampaignRunner` once, on its first chunk."""

    def __init__(self, settings: dict, trained: Path | None, kind: str, thresholds=None):
        self.settings, self.trained, self.kind = settings, trained, kind
        self.thresholds = thresholds

    def __call__(self, ids: list[int]) -> list[dict]:
        import json
        import traceback

        from ...campaign import RunFailed

        key = (json.dumps(self.settings, sort_keys=True), str(self.trained))
        if key not in _RUNNERS:
            _RUNNERS[key] = CampaignRunner(self.settings, self.trained)
        rows = []
        for i in ids:
            try:
                rows += _RUNNERS[key].rows(i, self.kind, self.thresholds)
            except Exception as err:  # a diverging run is a row; anything else names its run
                raise RunFailed(
                    i, self.kind, f"{type(err).__name__}: {err}", traceback.format_exc()
                ) from None
        return rows


def _fault_metrics(a, eta_hat, truth, threshold, scenario, model) -> dict:
    from ...decisions import fdi_statistics, window_peaks
    from ...metrics import detection_metrics

    t = a["t"]
    fa_active = np.asarray(jax.vmap(scenario.actuator_active)(jnp.asarray(t)))
    fs_active = np.asarray(jax.vmap(scenario.sensor_active)(jnp.asarray(t)))
    loss = truth["eta"] != 1.0
    after = t >= DECISIONS["arm_after_s"]
    healthy = ~fa_active & after[:, None]
    det = decide({"t": t, "eta_hat": eta_hat, "fs_hat": a["fs_hat"]}, threshold, model)
    active = np.concatenate([fa_active, fs_active], axis=1)
    dm = detection_metrics(
        t,
        alarm=det.alarm,
        active=active,
        channels=det.channels,
        events=det.events,
        grace=DECISIONS["grace_s"],
    )
    delays = [m["max_delay_s"] for m in dm["channels"].values() if m["detected"]]
    peaks = window_peaks(
        t,
        fdi_statistics(eta_hat, a["fs_hat"]),
        active,
        dwell=DECISIONS["dwell_s"],
        arm_after=float(t[0]) + DECISIONS["arm_after_s"],
        grace=DECISIONS["grace_s"],
    )
    peak_row = {}
    for name, p in zip(det.channels, peaks):
        peak_row |= {f"{k} {name}": v for k, v in p.items()}
    band = []  # per wheel with a loss: seconds from its onset until eta_hat stays in band
    for i in range(loss.shape[1]):
        on = loss[:, i]
        if on.any():
            t_on = t[on]
            outside = np.flatnonzero(np.abs(eta_hat[on, i] - truth["eta"][on, i]) > 0.05)
            if not outside.size:
                band.append(0.0)
            elif outside[-1] == len(t_on) - 1:
                band.append(math.inf)  # still outside at the last faulty sample: never
            else:
                band.append(float(t_on[outside[-1] + 1] - t_on[0]))

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x)))) if np.size(x) else None

    return {
        "n_loss": int(loss.any(axis=0).sum()),
        "n_actuator_faults": int(fa_active.any(axis=0).sum()),
        "n_sensor_faults": int(fs_active.any(axis=0).sum()),
        "fa_rmse": rms(a["fa_hat"] - truth["fa"]),
        "fs_rmse": rms(a["fs_hat"] - truth["fs"]),
        "eta_error": float(np.abs(eta_hat - truth["eta"])[loss].mean()) if loss.any() else None,
        # None when no wheel lost effectiveness, or when one never entered the band
        "eta_time_to_band_s": max(band) if band and max(band) < math.inf else None,
        "eta_band_never": sum(b == math.inf for b in band),
        "leak_rms": rms(a["fa_hat"][healthy]),
        "leak_peak": float(np.abs(a["fa_hat"][healthy]).max()) if healthy.any() else None,
        "detection_delay_s": max(delays) if delays else None,
        "faults": dm["faults"],
        "detected": dm["detected"],
        "missed": dm["missed"],
        "false_alarms": dm["false_alarms"],
        **peak_row,
    }


def estimator_configuration(trained: Path | None = None) -> dict:
    """What the methods' estimates depend on besides the campaign's options: the observer
    settings, the Kalman filters' tuning and a SHA-256 of the trained estimators' weights.
    Kept in ``campaign.json``, so that a campaign is not resumed, mixing rows, after any of
    them changed (new defaults, retrained networks)."""
    import hashlib

    from . import LEARNED_OVERRIDES, OBSERVER_DEFAULTS, TRAINED_DIR

    folder = Path(trained) if trained else TRAINED_DIR
    digest = hashlib.sha256()
    for name in ("actuator.eqx", "sensor.eqx"):
        path = folder / name
        digest.update(path.read_bytes() if path.exists() else b"missing")
    return {
        "observer": {**OBSERVER_DEFAULTS, "learned_overrides": dict(LEARNED_OVERRIDES)},
        "kalman": KALMAN,
        "estimators_sha256": digest.hexdigest(),
    }


def campaign(
    out: Path,
    *,
    runs: int,
    methods=("md", "gd", "ukf"),
    calibration_runs: int = 8,
    chunk: int = 4,
    horizon: float = 60.0,
    seed: int = 0,
    noise_std: float = NOISE_STD,
    mismatch: bool = True,
    trained: Path | None = None,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress=None,
) -> dict:
    """Run (or resume) a campaign into ``out``; return its summary (also in summary.json).

    Chunks run on ``executor`` (`mirrorfdi.campaign.executor`: ``"local"`` with ``workers``
    processes, this one by default, or ``"ray"``); the rows do not depend on which, nor on
    how many workers. ``progress(done, total)`` follows every stored chunk, in runs over the
    calibration and fault runs together (those stored before this call included)."""
    from ...campaign import CampaignFailed, CampaignStore, RunFailed, chunks, run_chunks
    from ...campaign import executor as make_executor

    methods = tuple(methods)
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ValueError(f"unknown methods {bad}: expected some of {', '.join(METHODS)}.")
    if runs < 1 or calibration_runs < 1:
        raise ValueError(
            f"runs and calibration runs must be >= 1, got {runs} and {calibration_runs}."
        )
    settings = {
        "methods": list(methods),
        "runs": runs,
        "calibration_runs": calibration_runs,
        "chunk": chunk,
        "horizon_s": horizon,
        "dt_s": 1e-3,
        "seed": seed,
        "noise_std": noise_std,
        "mismatch": mismatch,
        "trained": str(trained) if trained else "shipped",
        "decisions": DECISIONS,
        **estimator_configuration(trained),
    }
    from . import Spacecraft

    names, _ = channels(Spacecraft())
    store = CampaignStore(out, settings, schema(names))  # refuses other settings at once
    start = time.perf_counter()
    plan = {"calibration": list(range(calibration_runs)), "fault": list(range(runs))}
    done = sum(
        len(part)
        for kind, ids in plan.items()
        for i, part in enumerate(chunks(ids, chunk))
        if store.done(kind, i)
    )
    done_before, total = done, calibration_runs + runs
    say = progress or (lambda *_: None)
    say(done, total)

    def on_chunk(n):
        nonlocal done
        done += n
        say(done, total)

    pool = make_executor(executor, workers=workers, address=address)
    try:
        task = ChunkTask(settings, trained, "calibration")
        run_chunks(store, "calibration", plan["calibration"], chunk, task, pool, on_chunk)
        thresholds = _thresholds(store.rows("calibration"), methods, names)
        at = {m: c.threshold for m, c in thresholds.items()}
        task = ChunkTask(settings, trained, "fault", at)
        run_chunks(store, "fault", plan["fault"], chunk, task, pool, on_chunk)
    except CampaignFailed as err:
        cause = err.__cause__
        if isinstance(cause, RunFailed) and cause.details:
            path = out / "errors" / f"{cause.kind}-{cause.run:05d}.txt"
            path.parent.mkdir(exist_ok=True)
            path.write_text(cause.details)
            raise CampaignFailed(f"{err} Its traceback: {path}.") from cause
        raise
    finally:
        pool.close()
    wall = time.perf_counter() - start
    run_now = done - done_before
    from ._campaign_report import write_summary

    return write_summary(
        out,
        store.rows("fault"),
        settings,
        thresholds,
        names,
        execution={
            "executor": pool.name,
            "workers": pool.workers,
            "runs_this_session": run_now,
            "wall_s_this_session": wall,
            "runs_per_minute_this_session": 60.0 * run_now / wall if run_now else None,
        },
    )


def _thresholds(cal_rows, methods, names) -> dict:
    from ...diagnosis import thresholds_of
    from . import Spacecraft

    out = {}
    for m in methods:
        peaks = [
            [r[f"peak {n}"] for n in names]
            for r in cal_rows
            if r["method"] == m and not r["diverged"]
        ]
        if not peaks:
            raise DivergenceError(f"every calibration run of {m} diverged: no thresholds.")
        out[m] = thresholds_of(np.asarray(peaks), SETTINGS, threshold_floor(Spacecraft()))
    return out
