r"""Thresholds for a telemetry file, calibrated on fault-free runs that match it.

A decision threshold is only as good as the fault-free runs it comes from. Those of
`mirrorfdi diagnose` match the file in what can be read off it (its sample rate and length,
its noise, its control loop's period, the range of its wheel speeds) and span what cannot:
a plant that differs from the model as real plants do (`PLANT_TOLERANCE`), a manoeuvre that
is not the case study's, and a start off the reference. `CalibrationPlan` says all of it,
is written into the report, and keys a cache of calibrations, so that the files of one
spacecraft calibrate once.
"""

import dataclasses
import functools
import hashlib
import json
import math
from concurrent.futures import Future
from pathlib import Path

import numpy as np

#: What the calibration runs assume of the plant beyond what the file shows, and why.
PLANT_TOLERANCE = {
    # each principal moment of inertia 5 % off the model's, up or down (the runs take the
    # bound: a mass-properties table is rarely better, and a peak grows with the error)
    "inertia_fraction": 0.05,
    # each wheel axis tilted by 1 deg from the pyramid's, in a random direction
    "axis_tilt_deg": 1.0,
    # rad per axis: the plant starts this far off its reference at most (uniform), so that
    # the runs see a start transient; the observer starts on the first sample
    "attitude_offset_rad": 0.01,
}
#: The manoeuvre of a run: the case study's reference with its amplitudes scaled by
#: U[0.5, 1.5] per axis and uniform phases, as for the learned features' training data.
REFERENCE_SCALE = (0.5, 1.5)
#: The layout of a cached calibration: raise it when what `calibrate` stores changes, or
#: the runs it comes from (2: the runs integrated in `CalibrationPlan.step_s`, not 1 ms).
CACHE_FORMAT = 2
#: s: the longest step the calibration runs are integrated in. Between control updates the
#: plant integrates a held command, so RK4 steps as long as the control period are as exact
#: as the simulator's 1 ms ones where the dynamics are slow: on 60 s fault-free runs of the
#: plan of a 100 Hz file (100 Hz control, no noise), 10 ms steps against 1 ms moved the
#: recorded outputs by at most 2e-14 rad without wheel momentum, and with wheels drawn in
#: +-100, 300, 600 and 1000 rad/s by 3.5e-12, 1.8e-10, 2.8e-7 and 1.2e-6 rad (the
#: gyroscopic coupling of fast wheels; 7.3e-8 at 5 ms and 1000 rad/s), against the
#: 1e-4 rad of noise the runs carry; a run took 0.08 to 0.13 s instead of 0.42 to 0.53 s.
MAX_STEP_S = 0.01
#: The wheel-speed range of the calibration runs is the file's, rounded up to this (rad/s:
#: 100 rpm), and the noise the file's, to the nearest of 10 steps per decade, so that the
#: files of one spacecraft share a calibration (``calibration_cache``).
WHEEL_SPEED_GRID = 100 * 2 * math.pi / 60
NOISE_STEPS_PER_DECADE = 10


def noise_grid(std: float) -> float:
    """``std`` to the nearest of `NOISE_STEPS_PER_DECADE` steps per decade (0 stays 0)."""
    if std <= 0:
        return 0.0
    n = NOISE_STEPS_PER_DECADE
    return float(f"{10 ** (round(n * math.log10(std)) / n):.3g}")


def pool_wheels(peaks: np.ndarray) -> np.ndarray:
    """The fault-free peaks (runs, 4 wheels + 3 sensors) with every wheel's replaced by the
    largest of the run's four: over random manoeuvres and random directions of the plant's
    differences the four wheels of the pyramid are alike, so each run gives four samples of
    one wheel's peak, and one threshold serves them all."""
    pooled = peaks.copy()
    pooled[:, :4] = peaks[:, :4].max(axis=1, keepdims=True)
    return pooled


@dataclasses.dataclass(frozen=True)
class CalibrationPlan:
    """The fault-free runs of one calibration.

    ``n_samples`` telemetry samples every ``every`` steps of the simulator's `DT`, the
    controller every ``control_every`` steps (zero-order hold); white noise of std
    ``attitude_noise`` (rad) and ``rate_noise`` (rad/s); wheels spinning from speeds drawn
    uniformly in +-``wheel_speed_max`` (rad/s) when the model has wheel momentum, none
    otherwise (``None``); ``runs`` runs from ``seed``; the `PLANT_TOLERANCE` entries.
    """

    n_samples: int
    every: int
    control_every: int
    attitude_noise: float
    rate_noise: float
    wheel_speed_max: float | None
    runs: int
    seed: int = 2000
    #: rad/s: white noise on the recorded wheel speeds (the file's tachometers')
    wheel_speed_noise: float = 0.0
    inertia_fraction: float = PLANT_TOLERANCE["inertia_fraction"]
    axis_tilt_deg: float = PLANT_TOLERANCE["axis_tilt_deg"]
    attitude_offset_rad: float = PLANT_TOLERANCE["attitude_offset_rad"]

    @property
    def horizon(self) -> float:
        from . import DT

        return (self.n_samples - 1) * self.every * DT

    @property
    def step_in_dt(self) -> int:
        """The runs' integration step in the simulator's `DT`: the largest that divides both
        the record interval ``every`` and the control period, at most `MAX_STEP_S` (1 for a
        loop at the simulator's rate)."""
        from . import DT

        common = math.gcd(self.every, self.control_every)
        longest = max(1, int(MAX_STEP_S / DT + 1e-9))
        return max(k for k in range(1, min(common, longest) + 1) if common % k == 0)

    @property
    def step_s(self) -> float:
        """s: the runs' RK4 step (`step_in_dt`)."""
        from . import DT

        return self.step_in_dt * DT

    def to_json(self) -> dict:
        return dataclasses.asdict(self) | {"step_s": self.step_s}

    def key(self, method: str, trained: Path | None) -> str:
        """What names a calibration in a cache: the plan, the method, the estimators and the
        layout of the cached entry (`CACHE_FORMAT`)."""
        what = {
            "plan": self.to_json(),
            "method": method,
            "trained": str(trained or ""),
            "format": CACHE_FORMAT,
        }
        return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:16]

    def describe(self) -> str:
        """One paragraph for the report."""
        from . import DT
        from ._telemetry import rpm

        wheels = (
            "wheels at rest"
            if self.wheel_speed_max == 0
            else f"wheel speeds drawn in +-{rpm(self.wheel_speed_max):.0f} rpm"
            if self.wheel_speed_max is not None
            else "no wheel momentum (the model's plant)"
        )
        return (
            f"{self.runs} fault-free runs of {self.horizon:g} s, recorded every "
            f"{self.every * DT:g} s (integrated in steps of {self.step_s:g} s), the control "
            f"loop at {1 / (self.control_every * DT):g} Hz with a zero-order hold, white "
            f"noise of {self.attitude_noise:.3g} rad and {self.rate_noise:.3g} rad/s"
            + (
                f" ({self.wheel_speed_noise:.3g} rad/s on the wheel speeds)"
                if self.wheel_speed_noise
                else ""
            )
            + f", {wheels}; each with a plant that differs from the "
            f"model: every principal inertia {100 * self.inertia_fraction:g} % off (up or "
            f"down at random), every wheel axis tilted by {self.axis_tilt_deg:g} deg, and "
            "the wheels' inertia counted in the body's in every other run; a random "
            f"manoeuvre (the reference's amplitudes x U{REFERENCE_SCALE}, random phases) "
            f"from up to {self.attitude_offset_rad:g} rad off it."
        )


def calibration_run(plan: CalibrationPlan, i: int):
    """Run ``i`` of ``plan``: (t, y, u_cmd, wheel speeds or None) at the telemetry samples,
    and what was drawn."""
    import jax.numpy as jnp

    from . import (
        DT,
        INERTIA_DIAG,
        REFERENCE_AMPLITUDE,
        SinusoidalReference,
        Spacecraft,
        run_scenario,
        wheel_axes,
    )

    rng = np.random.default_rng([plan.seed, i])
    scale = 1.0 + plan.inertia_fraction * rng.choice([-1.0, 1.0], 3)
    axes = np.asarray(wheel_axes())
    v = rng.standard_normal((3, 4))
    v -= axes * np.sum(v * axes, axis=0, keepdims=True)  # perpendicular to each axis
    v /= np.linalg.norm(v, axis=0, keepdims=True)
    tilt = math.radians(plan.axis_tilt_deg)
    momentum = plan.wheel_speed_max is not None
    plant = Spacecraft(
        inertia=np.diag(np.asarray(INERTIA_DIAG) * scale),
        axes=math.cos(tilt) * axes + math.sin(tilt) * v,
        wheel_momentum=momentum,
        wheels_in_inertia=i % 2 == 0,
    )
    reference = SinusoidalReference(
        amplitude=np.asarray(REFERENCE_AMPLITUDE) * rng.uniform(*REFERENCE_SCALE, 3),
        phase=rng.uniform(0.0, 2 * math.pi, 3),
    )
    offset = rng.uniform(-plan.attitude_offset_rad, plan.attitude_offset_rad, 3)
    speed0 = rng.uniform(-1.0, 1.0, 4) * plan.wheel_speed_max if momentum else None
    run = run_scenario(
        "nominal",
        horizon=plan.horizon,
        dt=plan.step_s,
        seed=plan.seed + i,
        attitude_noise=plan.attitude_noise,
        rate_noise=plan.rate_noise,
        control_rate=1.0 / (plan.control_every * DT),
        attitude_offset=jnp.asarray(offset),
        wheel_speed0=None if speed0 is None else jnp.asarray(speed0),
        plant=plant,
        reference=reference,
        save_every=plan.every // plan.step_in_dt,
    )
    tr = run.trajectory
    speeds = None
    if momentum:
        speeds = np.asarray(tr.x)[:, 6:10]
        speeds = speeds + plan.wheel_speed_noise * rng.standard_normal(speeds.shape)
    drawn = {
        "inertia_scale": scale.tolist(),
        "wheels_in_inertia": i % 2 == 0,
        "attitude_offset_rad": offset.tolist(),
        "wheel_speed0_rad_s": None if speed0 is None else speed0.tolist(),
    }
    return (np.asarray(tr.t), np.asarray(tr.y), np.asarray(tr.u_cmd), speeds), drawn


def load_cached(cache: Path | None, key: str) -> dict | None:
    """A calibration saved under ``key`` in the folder ``cache``, or None."""
    if cache is None:
        return None
    path = Path(cache) / f"calibration-{key}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def save_cached(cache: Path | None, key: str, entry: dict) -> None:
    if cache is None:
        return
    Path(cache).mkdir(parents=True, exist_ok=True)
    path = Path(cache) / f"calibration-{key}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(entry, indent=2) + "\n")
    tmp.replace(path)  # a reader never sees half a file


#: The eta_hat each wheel statistic comes from, by the name of its wheel decisions.
WHEEL_SOURCES = {"observer": "eta_hat_observer", "wheel speeds": "eta_hat_wheel_speed"}


def start_calibration_runs(
    plan: CalibrationPlan | None, method: str, trained: Path | None, cache: Path | None, pool
) -> list[Future] | None:
    """The simulations of ``plan``'s runs, started in ``pool`` (`calibration_run`, in
    order); None when there is no plan or the ``cache`` holds its calibration already. A
    diagnosis starts them first, so that they run while its observer is checked and built.
    The first run is traced and compiled alone: the others wait for it, since threads that
    call one program for the first time at once each trace it, and tracing holds the
    interpreter lock."""
    if plan is None or load_cached(cache, plan.key(method, trained)) is not None:
        return None
    first = pool.submit(calibration_run, plan, 0)

    def after_the_first(i):
        first.result()
        return calibration_run(plan, i)

    return [first] + [pool.submit(after_the_first, i) for i in range(1, plan.runs)]


def calibrate(est, plan: CalibrationPlan, cache, say, pool=None, simulations=None):
    """The `Calibration` of each wheel source of ``plan`` ({"observer": ..., "wheel speeds":
    ...} when the runs have wheel speeds; the sensor channels are the estimator's in both),
    from the ``cache`` when it holds them, and whether they were cached. The peaks and
    thresholds are the generic diagnosis's (`mirrorfdi.diagnosis.fault_free_peaks`, each run
    observed in a thread of ``pool``), the wheels' pooled (`pool_wheels`). ``simulations``:
    the runs' futures from `start_calibration_runs` in the same ``pool`` (submitted before
    any observation, so that none waits on a run queued behind it), or None to simulate
    each run where it is observed."""
    from ...decisions import fdi_statistics
    from ...diagnosis import fault_free_peaks, thresholds_of
    from ._reproduce import SETTINGS, threshold_floor

    key = plan.key(est.method, est.trained)
    entry = load_cached(cache, key)
    cached = entry is not None
    if entry is None:
        drawn = [None] * plan.runs

        def record(i):
            say(f"calibrating: fault-free run {i + 1} of {plan.runs} ({plan.horizon:g} s)")
            run = calibration_run(plan, i) if simulations is None else simulations[i].result()
            made, drawn[i] = run
            return made

        def statistics(_record, r):
            return {
                source: fdi_statistics(r[name], r["fs_hat"])
                for source, name in WHEEL_SOURCES.items()
                if name in r
            }

        records = [functools.partial(record, i) for i in range(plan.runs)]
        peaks = fault_free_peaks(records, est.observe, statistics, SETTINGS, pool=pool)
        peaks = {source: p.tolist() for source, p in peaks.items()}
        entry = {"plan": plan.to_json(), "method": est.method, "peaks": peaks, "runs": drawn}
        save_cached(cache, key, entry)
    floor = threshold_floor(est.model)
    calibrations = {
        source: thresholds_of(pool_wheels(np.asarray(p, dtype=float)), SETTINGS, floor)
        for source, p in entry["peaks"].items()
    }
    return calibrations, cached
