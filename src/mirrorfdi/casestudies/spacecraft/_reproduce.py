r"""The paper's numerical case study, reproduced end to end (docs/decisions.md).

Scenarios A and B, each with every method (MD and GD with the learned features, and the
augmented-state EKF and UKF), without noise and with attitude / rate noise of std
`NOISE_STD` for several seeds. Decision thresholds are calibrated per method on fault-free
runs with the same noise (`DECISIONS`), and the same settings serve every scenario: nothing
is tuned per scenario. What comes out: per run the raw estimates and the truth, metrics,
alarms and events; across runs the tables, our Scenario-B targets and the paper's claims, each
checked from the numbers computed here.
"""

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

NOISE_STD = 1e-4  # rad on attitude, rad/s on rates
METHODS = ("md", "gd", "ekf", "ukf")
#: Record every 10th 1 ms sample (100 Hz): what the decisions, metrics and figures use.
SAVE_EVERY = 10
#: rad: how near zero a healthy sensor's estimate is held (the yaw target and claim, and
#: the least sensor threshold).
HEALTHY_SENSOR_BAND = 2e-3
#: One set of decision settings for every method and scenario.
DECISIONS = {
    "eta_window_s": 4.0,  # sliding window of the effectiveness estimate
    # s: u and fa_hat averaged over the observer's time constant (1 / 5 1/s) before the
    # ratio, so that the noise in u does not pull eta_hat towards 1 (docs/decisions.md)
    "eta_smooth_s": 0.2,
    # N m: eta_hat is held where a wheel's torque RMS over the window (after the 0.2 s mean)
    # is below this. Another fault's leak into a wheel's estimate, 0.08 mN m (median on the
    # tuning scenarios), would read as a 0.05 change of effectiveness at 1.5 mN m; 2 mN m is
    # the largest gate of the grid 1.5 / 2 / 2.5 / 3 that kept every method's longest
    # detection delay on those scenarios within 0.4 s of the ungated one (docs/decisions.md)
    "eta_min_excitation_N_m": 2e-3,
    "dwell_s": 0.25,  # above the threshold this long to raise an alarm
    "clear_after_s": 1.0,  # below it this long to clear one (sinusoidal faults cross zero)
    "arm_after_s": 5.0,  # the observer's start transient (5 mrad initial error) is not a fault
    "false_alarm_rate_per_run": 0.01,
    "margin": 1.2,  # thresholds = margin x the calibrated quantile of fault-free peaks
    "actuator_floor": 0.05,  # an effectiveness change inside the 0.05 band is not reported
    # rad: nor a sensor estimate within 2 mrad, the band a healthy sensor's estimate is held
    # to. Fault-free runs cannot size this part: the wheel faults leak into the sensor
    # estimates at the mrad level, and without any fault those stay within microradians.
    "sensor_floor": HEALTHY_SENSOR_BAND,
    "grace_s": 4.0,  # a detection up to one eta window after a fault ends still counts
}
#: `effectiveness` keywords from `DECISIONS`.
ETA_SETTINGS = {
    "window": DECISIONS["eta_window_s"],
    "smooth": DECISIONS["eta_smooth_s"],
    "min_excitation": DECISIONS["eta_min_excitation_N_m"],
}
#: `excitation` keywords: the same window and mean.
EXCITATION_SETTINGS = {k: ETA_SETTINGS[k] for k in ("window", "smooth")}
#: Augmented-state filters: z = (x, eta, fs) diagonals. P0: the observer's initial
#: attitude error (5 mrad), exact rates, and sensors that start healthy (1e-8 rad^2: with
#: 1e-4, as much as the attitude, the filters split the 5 mrad start error between attitude
#: and sensor states, which the outputs cannot tell apart, and kept 2.5 mrad in both); R: the
#: noise variance; the random-walk rates of eta (1e-2 per s) and fs (1e-6 rad^2 per s), the
#: rates' process noise and P0 of fs are the best of the grid of
#: benchmarks/kalman_tuning.py on random training scenarios (docs/observers.md).
KALMAN = {
    "P0": (1e-4,) * 3 + (1e-6,) * 3 + (1e-2,) * 4 + (1e-8,) * 3,
    "q": (1e-8,) * 6 + (1e-2,) * 4 + (1e-6,) * 3,
    "R": (NOISE_STD**2,) * 6,
}
HEALTHY_WHEELS = (0, 3)
FAULTY_WHEELS = {1: (20.0, 50.0), 2: (10.0, 35.0)}  # wheel index: fault window (s)
FAULTY_SENSORS = {0: (15.0, 50.0), 1: (20.0, 55.0)}  # roll, pitch
FIRST_FAULT_S = 10.0
#: What happens when in Scenario B, to say where a target is missed.
SCENARIO_B_EVENTS = (
    (0.0, "the start (observer 5 mrad off in attitude)"),
    (10.0, "wheel 3's fault onset"),
    (15.0, "the roll sensor fault's onset"),
    (20.0, "the onsets of wheel 2's and the pitch sensor's faults"),
    (35.0, "wheel 3's recovery"),
    (50.0, "wheel 2's recovery and the end of the roll sensor fault"),
    (55.0, "the end of the pitch sensor fault"),
)


def _num(x, scale: float = 1.0, spec: str = ".3g") -> str:
    """A number for the report's prose; an en dash where the run had no such time."""
    return "–" if x is None else format(x * scale, spec)


def _after_event(t: float) -> str:
    at, what = max((e for e in SCENARIO_B_EVENTS if e[0] <= t), key=lambda e: e[0])
    return f"t = {t:.2f} s, {t - at:.2f} s after {what}"


SETTLE_S = 5.0  # targets are checked from 5 s after an onset (and after the first 5 s)
#: How near its truth an effectiveness estimate is held by the targets (and how near 1 a
#: healthy wheel's).
ETA_BAND = 0.05
#: What a run's estimates.npz holds (reproduce and diagnose; `mirrorfdi observe` writes the
#: same): the observer's arrays, eta_hat, and the excitation it divides by.
SAVED_ESTIMATES = ("t", "x_hat", "fa_hat", "fs_hat", "eta_hat", "excitation", "r", "missing")
#: The wheels' null direction n of the default pyramid (A n = 0): torques along it move
#: nothing, so the outputs cannot see that part of an actuator-fault estimate.
NULL_DIRECTION = np.array([1.0, -1.0, 1.0, -1.0]) / 2.0


@dataclasses.dataclass(frozen=True)
class RunSpec:
    scenario: str
    method: str
    noise: bool
    seed: int = 0
    #: the actuator features shared by every wheel, without the own-torque prior (the
    #: paper's observer; Scenario B's comparison of the two in the report)
    shared: bool = False

    @property
    def label(self) -> str:
        return (
            f"{self.scenario}-{self.method}"
            + ("-shared" if self.shared else "")
            + (f"-noise-{self.seed}" if self.noise else "")
        )


def plan(methods=METHODS, seeds=3, scenarios=("A", "B")) -> list[RunSpec]:
    """Calibration runs (fault-free, with noise, seeds 1000 + i), the scenario runs, then
    MD and GD on Scenario B without noise and without the own-torque prior."""
    calib = [RunSpec("nominal", m, True, 1000 + i) for m in methods for i in range(seeds)]
    runs = [
        RunSpec(s, m, noise, seed)
        for m in methods
        for s in scenarios
        for noise, seed in [(False, 0)] + [(True, i) for i in range(seeds)]
    ]
    shared = [RunSpec("B", m, False, shared=True) for m in ("md", "gd") if "B" in scenarios]
    return calib + runs + shared


def method_observer(
    system, method: str, trained: Path | None = None, shared: bool = False, **settings
):
    """The observer of each method, with the case-study settings of every scenario
    (``shared``: MD or GD without the own-torque prior; ``settings`` override MD's and GD's
    `OBSERVER_DEFAULTS`)."""
    from . import observer, observer_initial_state

    if method in ("md", "gd"):
        return observer(
            system, method, "learned", trained=trained, own_torque_only=not shared, **settings
        )
    from ...observers import AugmentedEKF, AugmentedUKF

    cls = {"ekf": AugmentedEKF, "ukf": AugmentedUKF}.get(method)
    if cls is None:
        raise ValueError(f"unknown method {method!r}: expected one of {', '.join(METHODS)}.")
    return cls(
        x_hat0=observer_initial_state(system), **{k: jnp.asarray(v) for k, v in KALMAN.items()}
    )


def simulate_run(spec: RunSpec, system, obs, *, horizon: float) -> dict[str, np.ndarray]:
    """Co-simulate one run; the observer's `ESTIMATE_ARRAYS`, ``eta_hat``, and the truth."""
    from ...decisions import effectiveness, excitation
    from ...observers import from_trajectory
    from . import run_scenario, scenario

    case = run_scenario(
        spec.scenario,
        horizon=horizon,
        noise_std=NOISE_STD if spec.noise else 0.0,
        seed=spec.seed,
        observer=obs,
        save_every=SAVE_EVERY,
    )
    traj = case.trajectory
    run = from_trajectory(system, obs, traj).raise_if_diverged()
    out = run.arrays()
    out["eta_hat"] = effectiveness(out["t"], np.asarray(run.u), out["fa_hat"], **ETA_SETTINGS)
    out["excitation"] = excitation(out["t"], np.asarray(run.u), **EXCITATION_SETTINGS)
    chosen = scenario(spec.scenario)
    out.update(
        u=np.asarray(run.u),
        x=np.asarray(traj.x),
        eta=np.asarray(traj.eta),
        fa=np.asarray(traj.fa),
        fs=np.asarray(traj.fs),
        fa_active=np.asarray(jax.vmap(chosen.actuator_active)(traj.t)),
        fs_active=np.asarray(jax.vmap(chosen.sensor_active)(traj.t)),
    )
    return out


_WORKER: dict = {}


def _run_one(spec: RunSpec, horizon: float, trained: Path | None):
    """One run in this process, with the observers built once per process."""
    from ... import enable_x64
    from . import Spacecraft

    enable_x64()  # a spawned worker starts in JAX's default 32-bit mode
    system = _WORKER.setdefault("system", Spacecraft())
    key = (spec.method, trained, spec.shared)
    if key not in _WORKER:
        _WORKER[key] = method_observer(system, spec.method, trained, spec.shared)
    return spec, simulate_run(spec, system, _WORKER[key], horizon=horizon)


def _run_all(specs, horizon, trained, jobs):
    """(spec, result) as the runs finish."""
    if jobs == 1:
        for spec in specs:
            yield _run_one(spec, horizon, trained)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: a forked JAX runtime can deadlock
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(jobs, mp_context=context) as pool:
        futures = [pool.submit(_run_one, spec, horizon, trained) for spec in specs]
        for future in as_completed(futures):
            yield future.result()


def _statistics(r):
    from ...decisions import fdi_statistics

    return fdi_statistics(r["eta_hat"], r["fs_hat"])


def threshold_floor(system) -> np.ndarray:
    """The least threshold of each channel (wheels, then sensors)."""
    return np.array(
        [DECISIONS["actuator_floor"]] * system.n_actuator_faults
        + [DECISIONS["sensor_floor"]] * system.n_sensor_faults
    )


def calibrate(runs: list[dict], system):
    """Thresholds of one method from its fault-free runs."""
    from ...decisions import calibrate_thresholds

    floor = threshold_floor(system)
    return calibrate_thresholds(
        runs[0]["t"],
        np.stack([_statistics(r) for r in runs]),
        dwell=DECISIONS["dwell_s"],
        false_alarm_rate=DECISIONS["false_alarm_rate_per_run"],
        margin=DECISIONS["margin"],
        floor=floor,
        arm_after=DECISIONS["arm_after_s"],
    )


def channels(system) -> tuple[tuple[str, ...], tuple[str, ...]]:
    names = tuple(system.actuator_fault_names) + tuple(system.sensor_fault_names)
    kinds = ("actuator",) * system.n_actuator_faults + ("sensor",) * system.n_sensor_faults
    return names, kinds


def decide(r: dict, threshold, system):
    """Alarms and events of one run (arms `DECISIONS` ``arm_after_s`` after its first sample)."""
    from ...decisions import detect

    names, kinds = channels(system)
    return detect(
        r["t"],
        _statistics(r),
        threshold,
        dwell=DECISIONS["dwell_s"],
        clear_after=DECISIONS["clear_after_s"],
        arm_after=float(r["t"][0]) + DECISIONS["arm_after_s"],
        channels=names,
        kinds=kinds,
        estimate=np.concatenate([r["eta_hat"], r["fs_hat"]], axis=1),
    )


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a)))) if np.size(a) else None


def _norm_rms(a):
    """RMS over the samples (first axis) of each sample's length (a vector per row)."""
    a = np.asarray(a, dtype=float)
    if not a.size:
        return None
    return float(np.sqrt(np.mean(np.sum(a.reshape(len(a), -1) ** 2, axis=1))))


def _ratio(a, b):
    """a / b, or None where either is missing or b is 0 (nothing to compare with)."""
    return None if a is None or b is None or b == 0 else a / b


def _share(part_rms, whole_rms):
    """The share of the whole's mean square that the part holds."""
    r = _ratio(part_rms, whole_rms)
    return None if r is None else r**2


def _peak(a):
    return float(np.abs(a).max()) if np.size(a) else None


def evaluate(r: dict, detection, system) -> dict:
    """Estimation and detection metrics of one run, and the figures the targets need."""
    from ...metrics import detection_metrics, estimation_metrics

    names, _ = channels(system)
    t = r["t"]
    est = estimation_metrics(
        t,
        fa=r["fa"],
        fa_hat=r["fa_hat"],
        fa_active=r["fa_active"],
        fs=r["fs"],
        fs_hat=r["fs_hat"],
        fs_active=r["fs_active"],
        x=r["x"],
        x_hat=r["x_hat"],
        actuator_names=system.actuator_fault_names,
        sensor_names=system.sensor_fault_names,
        state_names=system.state_names,
        eta=r["eta"],
        eta_hat=r["eta_hat"],
        eta_band=ETA_BAND,
        eta_lag=DECISIONS["eta_window_s"] + DECISIONS["eta_smooth_s"],
    )
    active = np.concatenate([r["fa_active"], r["fs_active"]], axis=1)
    det = detection_metrics(
        t,
        alarm=detection.alarm,
        active=active,
        channels=names,
        events=detection.events,
        grace=DECISIONS["grace_s"],
    )
    after = t >= SETTLE_S
    healthy_a = ~r["fa_active"]
    null = NULL_DIRECTION
    fa_error = (r["fa_hat"] - r["fa"])[after]
    summary = {
        "actuator_fault_rmse": _rms(r["fa_hat"] - r["fa"]),
        "healthy_wheel_leakage_rms": _rms(r["fa_hat"][healthy_a]),
        "healthy_wheel_leakage_peak": _peak(r["fa_hat"][healthy_a & after[:, None]]),
        "eta_mean_abs_error_faulty": float(
            np.mean(
                [
                    np.abs(r["eta_hat"] - r["eta"])[r["fa_active"][:, i], i].mean()
                    for i in range(r["eta"].shape[1])
                    if r["fa_active"][:, i].any()
                ]
            )
        )
        if r["fa_active"].any()
        else None,
        "attitude_rmse": _rms((r["x_hat"] - r["x"])[after, :3]),
        "rate_rmse": _rms((r["x_hat"] - r["x"])[after, 3:]),
        # what the state sees of the actuator-fault error e: the body torque A e, and what it
        # does not: n^T e along the null direction, which moves nothing (N m, RMS of the
        # vectors' lengths after 5 s, like the state errors; the report's figure plots them)
        "body_torque_error_rms": _norm_rms(fa_error @ np.asarray(system.axes).T),
        "null_direction_error_rms": _norm_rms(fa_error @ null),
        "null_direction_error_share": _share(_norm_rms(fa_error @ null), _norm_rms(fa_error)),
        "yaw_sensor_peak_after_5s": _peak(r["fs_hat"][after, 2]),
        "yaw_sensor_peak_at_s": float(t[after][np.argmax(np.abs(r["fs_hat"][after, 2]))]),
        "yaw_sensor_peak_after_20s": _peak(r["fs_hat"][t >= 20.0, 2]),
        "null_direction_rms": _rms(r["fa_hat"] @ null),
        "true_null_direction_rms": _rms(r["fa"] @ null),
        "first_alarm_s": detection.first_alarm_s(),
    }
    return {
        "estimation": est,
        "detection": det,
        "events": [e.to_json() for e in detection.events],
        "summary": summary,
    }


def targets_of_run(
    r: dict, ev: dict, gd_ev: dict | None, gd_run: dict | None = None
) -> dict[str, float | None]:
    """The values our Scenario-B targets are stated on, for one MD run (``gd_ev``
    and ``gd_run``: GD's evaluation and arrays on the same run, for the MD / GD ratios)."""
    from ...decisions import excitation

    t = r["t"]
    out = {}

    def worst(key, values, where):
        out[key] = _peak(values[where])
        if where.any():  # when it happened: the report relates it to the scenario's events
            out[key + "_at_s"] = float(t[where][np.argmax(np.abs(values[where]))])

    # the commanded torque's RMS over the eta window ending at each sample, what the ratio
    # divides by: how much it had to go on (the report compares the worst moment's with
    # the median over the target's own samples); runs saved before it was recorded lack it
    torque_rms = (
        r["excitation"] if "excitation" in r else excitation(t, r["u"], **EXCITATION_SETTINGS)
    )

    def eta_worst(key, i, values, where):
        worst(key, values, where)
        if key + "_at_s" in out:
            k = int(np.searchsorted(t, out[key + "_at_s"]))
            out[key + "_torque_rms"] = float(torque_rms[k, i])
            out[key + "_torque_rms_median"] = float(np.median(torque_rms[where, i]))
        # a peak can be a blip or the whole window: how long the estimate was out of band
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
        out[key + "_outside_band_s"] = dt * int(np.sum(np.abs(values[where]) > ETA_BAND))
        out[key + "_span_s"] = dt * int(np.sum(where))

    for i, (a, b) in FAULTY_WHEELS.items():
        w = (t >= a + SETTLE_S) & (t <= b)
        eta_worst(f"eta_w{i + 1}_max_error_from_5s", i, (r["eta_hat"] - r["eta"])[:, i], w)
    for i in HEALTHY_WHEELS:
        key = f"eta_w{i + 1}_max_deviation_after_5s"
        eta_worst(key, i, r["eta_hat"][:, i] - 1, t >= SETTLE_S)
    healthy = {f"wheel {i + 1}" for i in HEALTHY_WHEELS}
    alarms = [e["detected_at"] for e in ev["events"] if e["channel"] in healthy]
    out["healthy_wheel_alarms"] = len(alarms)
    out["healthy_wheel_alarms_at_s"] = alarms
    for j, (a, b) in FAULTY_SENSORS.items():
        w = (t >= a) & (t <= b)
        err, rms = _rms(r["fs_hat"][w, j] - r["fs"][w, j]), _rms(r["fs"][w, j])
        out[f"fs_{'rp'[j]}_rmse_over_fault_rms"] = None if err is None else err / rms
    worst("yaw_peak_after_5s", r["fs_hat"][:, 2], t >= SETTLE_S)
    out["yaw_peak_after_20s"] = _peak(r["fs_hat"][t >= 20.0, 2])
    first = ev["summary"]["first_alarm_s"]
    out["alarms_before_first_fault"] = int(first is not None and first < FIRST_FAULT_S)
    delays = [m["max_delay_s"] for m in ev["detection"]["channels"].values() if m["windows"]]
    out["max_detection_delay_s"] = (
        None if any(d is None for d in delays) else max(delays, default=None)
    )
    out["missed_detections"] = ev["detection"]["missed"]
    if gd_ev is not None:
        s, g = ev["summary"], gd_ev["summary"]
        out["actuator_rmse_md_over_gd"] = _ratio(s["actuator_fault_rmse"], g["actuator_fault_rmse"])
        out["leakage_md_over_gd"] = _ratio(
            s["healthy_wheel_leakage_rms"], g["healthy_wheel_leakage_rms"]
        )
    if gd_run is not None:
        out.update(_actuator_error_concentration(t, r, gd_run))
    return out


#: s: the interval over which the report looks for a transient that dominates an RMSE
WORST_INTERVAL_S = 1.0


def _actuator_error_concentration(t, md: dict, gd: dict) -> dict[str, float | int | None]:
    """Where MD's squared actuator-fault error concentrates (the `WORST_INTERVAL_S` that
    holds most of it), how much of GD's falls there, and the RMSE ratio outside it."""
    from ...metrics import worst_interval
    from . import MAX_WHEEL_TORQUE

    md_e2, gd_e2 = (np.sum((run["fa_hat"] - run["fa"]) ** 2, axis=1) for run in (md, gd))
    start, share, inside = worst_interval(t, md_e2, WORST_INTERVAL_S)
    limit = MAX_WHEEL_TORQUE * (1.0 - 1e-9)
    outside = _ratio(md_e2[~inside].sum(), gd_e2[~inside].sum()) if (~inside).any() else None
    return {
        "actuator_error_worst_interval_from_s": start,
        # how many wheels' commands reach the torque limit in it
        "actuator_error_worst_interval_saturated_wheels": int(
            np.sum(np.any(np.abs(md["u"][inside]) >= limit, axis=0))
        ),
        "actuator_error_share_md": share,
        "actuator_error_share_gd": _ratio(float(gd_e2[inside].sum()), float(gd_e2.sum())),
        "actuator_rmse_md_over_gd_outside_it": None if outside is None else float(np.sqrt(outside)),
    }


#: (key, rule, limit) of each target; rule "le": value <= limit.
TARGET_RULES = [
    ("eta_w2_max_error_from_5s", "le", ETA_BAND, "wheel 2: |eta_hat - eta| from 5 s after onset"),
    ("eta_w3_max_error_from_5s", "le", ETA_BAND, "wheel 3: |eta_hat - eta| from 5 s after onset"),
    ("eta_w1_max_deviation_after_5s", "le", ETA_BAND, "wheel 1: |eta_hat - 1| after 5 s"),
    ("eta_w4_max_deviation_after_5s", "le", ETA_BAND, "wheel 4: |eta_hat - 1| after 5 s"),
    ("healthy_wheel_alarms", "le", 0, "alarms on wheels 1 and 4"),
    ("fs_r_rmse_over_fault_rms", "le", 0.2, "roll sensor: RMSE / fault RMS over its window"),
    ("fs_p_rmse_over_fault_rms", "le", 0.2, "pitch sensor: RMSE / fault RMS over its window"),
    (
        "yaw_peak_after_5s",
        "le",
        HEALTHY_SENSOR_BAND,
        "healthy yaw sensor: peak |fs_hat| after 5 s (rad)",
    ),
    ("alarms_before_first_fault", "le", 0, "alarms before the first fault (10 s)"),
    ("max_detection_delay_s", "le", 3.0, "largest detection delay over faulty channels (s)"),
    ("missed_detections", "le", 0, "missed fault windows"),
    ("actuator_rmse_md_over_gd", "lt", 1.0, "actuator fault RMSE, MD / GD"),
    ("leakage_md_over_gd", "lt", 1.0, "leakage RMS of the wheels while healthy, MD / GD"),
]


#: Targets that compare MD with GD, stated for MD only.
RATIO_TARGETS = ("actuator_rmse_md_over_gd", "leakage_md_over_gd")


def _met(value, rule, limit):
    if value is None:
        return False
    return value <= limit if rule == "le" else value < limit


def check_targets(clean: dict, noisy: list[dict]) -> list[dict]:
    rows = []
    for key, rule, limit, what in TARGET_RULES:
        v = clean.get(key)
        values = [n.get(key) for n in noisy]
        med = None if not values or any(x is None for x in values) else float(np.median(values))
        rows.append(
            {
                "target": key,
                "what": what,
                "limit": limit,
                "rule": "<=" if rule == "le" else "<",
                "clean": v,
                "clean_met": _met(v, rule, limit),
                "noise_median": med,
                "noise_met": _met(med, rule, limit),
            }
        )
    return rows


def _median(values):
    """The median over the seeds, None if any seed has no value (a seed that missed a fault
    must not drop out of its delay's median)."""
    return None if not values or any(v is None for v in values) else float(np.median(values))


def _below(a, b) -> bool:
    """a < b, and false when either is missing (a claim cannot hold on no data)."""
    return a is not None and b is not None and bool(a < b)


def _in_healthy_band(peak) -> bool:
    return _below(peak, HEALTHY_SENSOR_BAND * (1 + 1e-12))  # the limit itself is inside


def claims(table: dict) -> list[dict]:
    """The paper's three claims, checked on the clean runs and on the noise median.

    ``table[(scenario, method, "clean"|"noise")]`` is a run summary (medians for noise)."""
    out = []
    for cond in ("clean", "noise"):
        for s in ("A", "B"):
            md, gd = table.get((s, "md", cond)), table.get((s, "gd", cond))
            if md is None or gd is None:
                continue
            ratio = _ratio(md["attitude_rmse"], gd["attitude_rmse"])
            out.append(
                {
                    "claim": "similar state error for MD and GD",
                    "scenario": s,
                    "condition": cond,
                    "rule": "attitude RMSE ratio MD/GD within [0.8, 1.25]",
                    "values": {
                        "md": md["attitude_rmse"],
                        "gd": gd["attitude_rmse"],
                        "ratio": ratio,
                        # not in the rule (the paper's figure compares the angles), shown
                        # because the rates are part of the state too
                        "rate_ratio": _ratio(md["rate_rmse"], gd["rate_rmse"]),
                        # why (also not in the rule): the state sees the actuator-fault
                        # error only through the body torque
                        "body_torque_ratio": _ratio(
                            md["body_torque_error_rms"], gd["body_torque_error_rms"]
                        ),
                        "md_null_direction_share": md["null_direction_error_share"],
                        "gd_null_direction_share": gd["null_direction_error_share"],
                    },
                    "holds": ratio is not None and bool(0.8 <= ratio <= 1.25),
                }
            )
            out.append(
                {
                    "claim": "MD estimates actuator faults more accurately",
                    "scenario": s,
                    "condition": cond,
                    "rule": "MD below GD on actuator-fault RMSE and on mean eta error of the "
                    "faulty wheels",
                    "values": {
                        "md_rmse": md["actuator_fault_rmse"],
                        "gd_rmse": gd["actuator_fault_rmse"],
                        "md_eta_error": md["eta_mean_abs_error_faulty"],
                        "gd_eta_error": gd["eta_mean_abs_error_faulty"],
                    },
                    "holds": _below(md["actuator_fault_rmse"], gd["actuator_fault_rmse"])
                    and _below(md["eta_mean_abs_error_faulty"], gd["eta_mean_abs_error_faulty"]),
                }
            )
            if s == "B":
                out.append(
                    {
                        "claim": "MD keeps the healthy yaw sensor channel near zero, GD drifts",
                        "scenario": s,
                        "condition": cond,
                        "rule": "peak |fs_hat yaw| after 5 s: MD <= 2 mrad and below GD",
                        "values": {
                            "md": md["yaw_sensor_peak_after_5s"],
                            "gd": gd["yaw_sensor_peak_after_5s"],
                            "md_peak_at_s": md["yaw_sensor_peak_at_s"],
                            "md_after_20s": md["yaw_sensor_peak_after_20s"],
                            "gd_after_20s": gd["yaw_sensor_peak_after_20s"],
                        },
                        "holds": _in_healthy_band(md["yaw_sensor_peak_after_5s"])
                        and _below(md["yaw_sensor_peak_after_5s"], gd["yaw_sensor_peak_after_5s"]),
                    }
                )
    return out


SUMMARY_COLUMNS = [
    ("actuator_fault_rmse", "fa RMSE (mN m)", 1e3),
    ("eta_mean_abs_error_faulty", "eta err faulty", 1.0),
    ("eta_settle_s", "eta settle (s)", 1.0),
    ("healthy_wheel_leakage_rms", "leak RMS (mN m)", 1e3),
    ("healthy_wheel_leakage_peak", "leak peak (mN m)", 1e3),
    ("attitude_rmse", "attitude RMSE (mrad)", 1e3),
    ("yaw_sensor_peak_after_5s", "yaw peak (mrad)", 1e3),
    ("fs_roll_rmse", "roll fs RMSE (mrad)", 1e3),
    ("fs_pitch_rmse", "pitch fs RMSE (mrad)", 1e3),
    ("max_delay_s", "max delay (s)", 1.0),
    ("false_alarms", "false alarms", 1),
    ("missed", "missed", 1),
]


def _flat_summary(ev: dict) -> dict:
    s = dict(ev["summary"])
    sensors = ev["estimation"]["sensors"]
    s["fs_roll_rmse"] = sensors["roll"]["rmse_fault"]
    s["fs_pitch_rmse"] = sensors["pitch"]["rmse_fault"]
    delays = [m["max_delay_s"] for m in ev["detection"]["channels"].values() if m["windows"]]
    s["max_delay_s"] = None if not delays or None in delays else max(delays)
    # the slowest faulty wheel's time to the band, None where one never settles
    settle = [
        m[f"eta_time_to_band_{ETA_BAND:g}_s"]
        for m in ev["estimation"]["actuators"].values()
        if m["fault_time_s"] > 0
    ]
    s["eta_settle_s"] = None if not settle or None in settle else max(settle)
    s["false_alarms"] = ev["detection"]["false_alarms"]
    s["missed"] = ev["detection"]["missed"]
    return s


def reproduce(
    out: Path,
    *,
    methods=METHODS,
    seeds: int = 3,
    horizon: float = 60.0,
    trained: Path | None = None,
    jobs: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Run the whole case study into ``out``; return the metrics written to metrics.json.

    ``jobs`` > 1 runs the simulations in that many processes (each run is one sequential
    scan, so a process keeps one core busy); the results do not depend on it."""

    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown methods {unknown}: expected some of {', '.join(METHODS)}.")
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1 (calibration needs fault-free runs), got {seeds}.")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}.")
    for needed in ("md", "gd"):
        if needed not in methods:
            raise ValueError("the paper's comparison needs both md and gd among the methods.")
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    specs = plan(methods, seeds)
    results = {}
    for k, (spec, r) in enumerate(_run_all(specs, horizon, trained, jobs)):
        if progress:
            progress(k + 1, len(specs), spec.label)
        results[spec] = r
        folder = out / "runs" / spec.label
        folder.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folder / "estimates.npz", **{k: r[k] for k in SAVED_ESTIMATES})
        np.savez_compressed(
            folder / "truth.npz",
            **{k: r[k] for k in ("t", "x", "eta", "fa", "fs", "u", "fa_active", "fs_active")},
        )
    if progress:
        progress(len(specs), len(specs), "decisions and metrics")
    results = {spec: results[spec] for spec in specs}  # plan order, however the runs finished
    return analyse(
        out, results, methods=methods, seeds=seeds, horizon=horizon, trained=trained, start=start
    )


def load_runs(out: Path, methods=METHODS, seeds: int = 3) -> dict:
    """The results of `reproduce` read back from ``out/runs`` (to redo the analysis)."""
    results = {}
    for spec in plan(methods, seeds):
        folder = out / "runs" / spec.label
        with np.load(folder / "estimates.npz") as e, np.load(folder / "truth.npz") as t:
            results[spec] = {**{k: e[k] for k in e.files}, **{k: t[k] for k in t.files}}
    return results


def analyse(out: Path, results: dict, *, methods, seeds, horizon, trained=None, start=None) -> dict:
    """Decisions, metrics, figures and report from the runs of `plan` (``results[spec]``)."""
    from ...metrics import markdown_table
    from . import Spacecraft

    start = time.perf_counter() if start is None else start
    system = Spacecraft()
    specs = list(results)
    names, _ = channels(system)
    calibration = {
        m: calibrate(
            [r for s, r in results.items() if s.scenario == "nominal" and s.method == m], system
        )
        for m in methods
    }
    evaluations, detections = {}, {}
    for spec, r in results.items():
        det = decide(r, calibration[spec.method].threshold, system)
        ev = evaluate(r, det, system)
        evaluations[spec] = ev
        detections[spec] = det
        (out / "runs" / spec.label / "metrics.json").write_text(json.dumps(ev, indent=2) + "\n")
    # one summary per scenario, method and condition (noise: the median over seeds)
    table = {}
    for s in ("A", "B"):
        for m in methods:
            clean = _flat_summary(evaluations[RunSpec(s, m, False)])
            noisy = [_flat_summary(evaluations[RunSpec(s, m, True, i)]) for i in range(seeds)]
            table[(s, m, "clean")] = clean
            table[(s, m, "noise")] = {k: _median([n[k] for n in noisy]) for k in clean}
    md_b = [RunSpec("B", "md", False)] + [RunSpec("B", "md", True, i) for i in range(seeds)]
    target_values = [
        targets_of_run(
            results[s],
            evaluations[s],
            evaluations[dataclasses.replace(s, method="gd")],
            results[dataclasses.replace(s, method="gd")],
        )
        for s in md_b
    ]
    targets = check_targets(target_values[0], target_values[1:])
    # the same targets for every other method: how hard each one is, not a ranking (the
    # MD / GD ratios have no counterpart and are left out)
    others, others_clean = {}, {}
    for m in methods:
        if m != "md":
            runs_m = [dataclasses.replace(s, method=m) for s in md_b]
            values = [targets_of_run(results[s], evaluations[s], None) for s in runs_m]
            others_clean[m] = values[0]
            others[m] = [
                row
                for row in check_targets(values[0], values[1:])
                if row["target"] not in RATIO_TARGETS
            ]
    claim_rows = claims(table)
    metrics = {
        "settings": {
            "horizon_s": horizon,
            "noise_std": NOISE_STD,
            "seeds": seeds,
            "methods": list(methods),
            "features": "learned",
            "trained": str(trained) if trained else "shipped",
            "decisions": DECISIONS,
            "kalman": {k: list(v) for k, v in KALMAN.items()},
            "record_rate_hz": 1.0 / (SAVE_EVERY * 1e-3),
        },
        "thresholds": {m: c.to_json(names) for m, c in calibration.items()},
        "summary": {f"{s}-{m}-{c}": v for (s, m, c), v in table.items()},
        "targets": targets,
        "target_values_per_run": {s.label: v for s, v in zip(md_b, target_values)},
        "targets_other_methods": others,
        "target_values_other_methods_B_clean": others_clean,
        "claims": claim_rows,
        "runs": {s.label: evaluations[s] for s in specs},
    }
    shared = {m: RunSpec("B", m, False, shared=True) for m in ("md", "gd")}
    if all(spec in evaluations for spec in shared.values()):
        metrics["shared_features_B_clean"] = {
            m: _flat_summary(evaluations[spec]) for m, spec in shared.items()
        }
    figures = _figures(out, results, detections, system, methods, seeds)
    metrics["figures"] = figures
    metrics["wall_s"] = time.perf_counter() - start
    from ... import __version__

    metrics["mirrorfdi_version"] = __version__
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (out / "report.md").write_text(_report(metrics, table, methods, seeds, markdown_table))
    return metrics


def _figures(out, results, detections, system, methods, seeds) -> list[str]:
    from ...geometry import default_order, isolability_along, relative_degree
    from ...plots import (
        channel_comparison_plot,
        event_timeline_plot,
        isolability_angles_plot,
        state_error_plot,
    )
    from . import nominal_samples

    mrad = 1e3
    written = []

    def save(fig, name):
        fig.savefig(out / name, dpi=100)
        written.append(name)

    for s in ("A", "B"):
        runs = {m: results[RunSpec(s, m, False)] for m in methods}
        t = runs["md"]["t"]
        save(
            state_error_plot(
                t,
                {
                    m.upper(): r["x_hat"][:, :3] - r["x"][:, :3]
                    for m, r in runs.items()
                    if m in ("md", "gd")
                },
                tuple(system.state_names[:3]),
                scale=mrad,
                unit="mrad",
                title=f"Scenario {s}: attitude estimation error, MD vs GD (no noise)",
            ),
            f"state_error_{s}.png",
        )
        save(
            channel_comparison_plot(
                t,
                {m.upper(): r["eta_hat"] for m, r in runs.items()},
                runs["md"]["eta"],
                tuple(system.actuator_fault_names),
                ylabel=r"$\hat\eta$",
                band=0.05,
                ylim=(-0.1, 1.5),
                title=f"Scenario {s}: wheel effectiveness (window {DECISIONS['eta_window_s']:g} s, "
                f"mean over {DECISIONS['eta_smooth_s']:g} s) "
                "against the truth +-0.05 (no noise)",
            ),
            f"eta_{s}.png",
        )
        save(
            channel_comparison_plot(
                t,
                {m.upper(): r["fa_hat"] for m, r in runs.items()},
                runs["md"]["fa"],
                tuple(system.actuator_fault_names),
                ylabel="$f_a$ (mN m)",
                scale=1e3,
                title=f"Scenario {s}: actuator fault estimates against the truth (no noise)",
            ),
            f"actuator_faults_{s}.png",
        )
        if s == "B":
            save(
                channel_comparison_plot(
                    t,
                    {m.upper(): r["fs_hat"] for m, r in runs.items()},
                    runs["md"]["fs"],
                    tuple(system.sensor_fault_names),
                    ylabel="$f_s$ (mrad)",
                    scale=mrad,
                    title="Scenario B: sensor fault estimates against the truth (no noise)",
                ),
                "sensor_faults_B.png",
            )
        active = np.concatenate([runs["md"]["fa_active"], runs["md"]["fs_active"]], axis=1)
        save(
            event_timeline_plot(
                t,
                {m.upper(): detections[RunSpec(s, m, False)].alarm for m in methods},
                active,
                channels(system)[0],
                title=f"Scenario {s}: alarms (no noise)",
            ),
            f"events_{s}.png",
        )
    save(_null_direction_figure(results, system, methods), "null_direction_B.png")
    nominal = nominal_samples(sample_step=0.1)
    order = default_order(relative_degree(system, nominal.x[0]))
    report = isolability_along(system, nominal.t, nominal.x, nominal.u_cmd, order=order)
    save(isolability_angles_plot(report), "isolability.png")
    return written


def _null_direction_figure(results, system, methods):
    """Scenario B without noise: the part of each actuator-fault estimate along the null
    direction, which the outputs cannot see, and the body-torque error, which they do."""
    from ...plots import channel_comparison_plot

    runs = {}
    for m in ("md", "gd"):
        for shared in (False, True):
            spec = RunSpec("B", m, False, shared=shared)
            if m in methods and spec in results:
                runs[m.upper() + (" shared" if shared else "")] = results[spec]
    axes = np.asarray(system.axes)
    first = next(iter(runs.values()))

    def split(fa_hat, fa):
        return np.stack(
            [fa_hat @ NULL_DIRECTION, np.linalg.norm((fa_hat - fa) @ axes.T, axis=1)], 1
        )

    return channel_comparison_plot(
        first["t"],
        {label: split(r["fa_hat"], r["fa"]) for label, r in runs.items()},
        np.stack([first["fa"] @ NULL_DIRECTION, np.zeros(len(first["t"]))], 1),
        ("n^T fa", "|A (fa_hat - fa)|"),
        ylabel="mN m",
        scale=1e3,
        title="Scenario B (no noise): the actuator estimates along the wheels' null direction "
        "n, which the outputs cannot see,\nand the body-torque error, which they do "
        "(shared: the actuator features shared by every wheel, as in the paper)",
    )


def _report(metrics, table, methods, seeds, markdown_table) -> str:
    s = metrics["settings"]
    lines = [
        "# mirrorfdi: the spacecraft case study, reproduced",
        "",
        f"The paper's Scenarios A and B (docs/spacecraft.md), {s['horizon_s']:g} s, methods "
        f"{', '.join(m.upper() for m in methods)} (MD and GD with the learned features); "
        f"without noise and with noise std {s['noise_std']:g} rad and rad/s over {seeds} "
        "seeds (noise rows: medians over the seeds). Decision thresholds calibrated per method "
        f"on {seeds} fault-free noisy runs; the same settings serve every scenario. "
        f"Produced by `mirrorfdi reproduce` (mirrorfdi {metrics['mirrorfdi_version']}) in "
        f"{metrics['wall_s']:.0f} s.",
        "",
        "## Targets (Scenario B, MD)",
        "",
    ]
    rows = [
        [
            r["what"],
            f"{r['rule']} {r['limit']:g}",
            r["clean"],
            "met" if r["clean_met"] else "**not met**",
            r["noise_median"],
            "met" if r["noise_met"] else "**not met**",
        ]
        for r in metrics["targets"]
    ]
    lines.append(markdown_table(["target", "limit", "no noise", "", "noise (median)", ""], rows))
    lines += _target_notes(metrics)
    lines += _other_methods_targets(metrics)
    lines += ["## The paper's claims", ""]
    rows = [
        [
            c["claim"],
            c["scenario"],
            c["condition"],
            c["rule"],
            ", ".join(f"{k} {_num(v)}" for k, v in c["values"].items()),
            "holds" if c["holds"] else "**does not hold**",
        ]
        for c in metrics["claims"]
    ]
    lines.append(markdown_table(["claim", "scenario", "runs", "rule", "values", ""], rows))
    lines += _claim_notes(metrics)
    lines += ["## Metrics", ""]
    header = ["scenario", "method", "runs"] + [c[1] for c in SUMMARY_COLUMNS]
    rows = []
    for (sc_, m, cond), v in table.items():
        rows.append(
            [sc_, m.upper(), cond]
            + [
                None if v[k] is None else (v[k] * f if f != 1 else v[k])
                for k, _, f in SUMMARY_COLUMNS
            ]
        )
    lines.append(markdown_table(header, rows))
    lines += [
        "fa RMSE over all wheels and the whole run; eta err: mean |eta_hat - eta| over the "
        "faulty wheels' windows; eta settle: the slowest faulty wheel's time from its onset "
        f"until eta_hat stays within {ETA_BAND:g} of the truth to the end of the window "
        f"(less its last {DECISIONS['eta_window_s'] + DECISIONS['eta_smooth_s']:g} s, which "
        "a windowed estimate cannot see recover; – where a wheel never settles, with noise in "
        "any seed); leakage: fa_hat of wheels while healthy (RMS; peak after 5 s); "
        "attitude RMSE after 5 s; yaw peak: healthy yaw sensor estimate after 5 s; "
        "roll / pitch fs RMSE over their fault windows; delays, false alarms and missed "
        "detections from the calibrated alarms.",
        "",
        "## Thresholds",
        "",
    ]
    names = list(next(iter(metrics["thresholds"].values()))["threshold"])

    def shown(c, n):  # a threshold the floor set, not the fault-free runs, is starred
        calibrated = c["margin"] * c["fault_free_peak_max"][n]
        return f"{c['threshold'][n]:.3g}" + ("*" if calibrated < c["floor"][n] else "")

    rows = [
        [m.upper()] + [shown(c, n) for n in names] + [c["n_runs"]]
        for m, c in metrics["thresholds"].items()
    ]
    lines.append(markdown_table(["method"] + names + ["runs"], rows))
    d = s["decisions"]
    lines += [
        f"Statistics |1 - eta_hat| per wheel and |fs_hat| (rad) per sensor, eta_hat over "
        f"{d['eta_window_s']:g} s of u and fa_hat averaged over {d['eta_smooth_s']:g} s, and "
        f"held where the wheel's torque RMS over that window is below "
        f"{d['eta_min_excitation_N_m'] * 1e3:g} mN m (a leak of another fault into a barely "
        "used wheel's estimate is not read as a loss); alarm after "
        f"{d['dwell_s']:g} s above, clear after {d['clear_after_s']:g} s below, armed from "
        f"{d['arm_after_s']:g} s; threshold = {d['margin']:g} x the largest fault-free peak "
        f"of the dwell-filtered statistic (with {seeds} calibration runs a per-run "
        f"false-alarm rate of {d['false_alarm_rate_per_run']:g} cannot be resolved: the "
        f"quantile is the largest peak), at least {d['actuator_floor']:g} on the wheels "
        f"and {d['sensor_floor'] * 1e3:g} mrad on the sensors. * the floor, not the "
        "fault-free runs, sets this threshold (their peak times the margin is below it): "
        "the floors are the bands that count as no fault, and a fault-free run stays well "
        "inside them.",
        "",
        "## Events (Scenario B, no noise)",
        "",
    ]
    rows = []
    for m in methods:
        for e in metrics["runs"][f"B-{m}"]["events"]:
            rows.append([m.upper(), e["channel"], e["detected_at"], e["cleared_at"], e["size"]])
    lines.append(
        markdown_table(["method", "channel", "detected at (s)", "cleared at (s)", "size"], rows)
    )
    lines += [
        "size: median eta_hat for a wheel, the largest |fs_hat| (rad, signed) for a sensor.",
        "",
    ]
    md_b, gd_b = metrics["runs"]["B-md"]["summary"], metrics["runs"]["B-gd"]["summary"]
    lines += [
        "## Why GD spreads a one-wheel fault over all four wheels",
        "",
        "The adaptation gradient of wheel j's weights is its features times z_j, where "
        "z = g^T M L r lies in the span of the body-torque directions A^T: it has no "
        "component along the wheels' null direction n = (1, -1, 1, -1)/2 (A n = 0). Along a "
        "feature that every wheel uses, gradient descent moves the four wheels' weights in "
        "proportion to z and so never moves n^T fa_hat. With the actuator features shared "
        "by all wheels, as in the paper, that holds for every feature: GD stays at the "
        "least-norm estimate that fits the outputs, which spreads a one-wheel fault "
        "(n^T fa != 0) over all four wheels. With the own-torque prior of the shipped "
        "observer (`own_torque_only`) each wheel's own torque feature belongs to that wheel "
        "alone, and moves n^T fa_hat at gamma_a sum_j n_j (u_j / u_s)^2 z_j: through the "
        "differences between the wheels' torques, not towards a sparse explanation as such; "
        "the learned features and the constant stay shared and blind to n. The elastic-net "
        "mirror map scales each weight's rate by the inverse of its curvature, which is "
        "large for empty weights and small for grown ones, so MD leaves the null direction "
        "with either features and prefers the sparse explanation. Measured here on "
        "Scenario B without noise: RMS of n^T fa_hat is "
        f"{_num(md_b['null_direction_rms'])} N m for MD and "
        f"{_num(gd_b['null_direction_rms'])} N m for GD, against "
        f"{_num(md_b['true_null_direction_rms'])} N m for the truth (over time, with both "
        "feature choices: the figure of the null direction, below).",
        "",
    ]
    if "shared_features_B_clean" in metrics:
        rows = [
            [label, m.upper()]
            + [_num(v[k], 1e3) for k in ("actuator_fault_rmse", "healthy_wheel_leakage_rms")]
            + [_num(v["eta_mean_abs_error_faulty"]), _num(v["null_direction_rms"], 1e3)]
            for label, runs in (
                (
                    "own torque (shipped)",
                    {m: metrics["runs"][f"B-{m}"]["summary"] for m in ("md", "gd")},
                ),
                ("shared (the paper's)", metrics["shared_features_B_clean"]),
            )
            for m, v in runs.items()
        ]
        lines += [
            "The same Scenario-B run (no noise) with the actuator features shared by every "
            "wheel (`own_torque_only=False`; runs `B-md-shared`, `B-gd-shared`) against the "
            "shipped observer; the rows marked shared are the paper's comparison:",
            "",
            markdown_table(
                [
                    "actuator features",
                    "method",
                    "fa RMSE (mN m)",
                    "leakage RMS (mN m)",
                    "eta error",
                    "RMS n^T fa_hat (mN m)",
                ],
                rows,
            ),
            "",
        ]
    lines += [
        "## Figures",
        "",
    ]
    captions = {
        "state_error": "attitude estimation error per angle, MD vs GD",
        "eta": "effectiveness per wheel against the truth",
        "actuator_faults": "actuator fault estimates per wheel",
        "sensor_faults": "sensor fault estimates per channel",
        "events": "alarm timeline",
        "isolability": "isolability: minimal principal angles along the nominal trajectory",
        "null_direction": "actuator estimates along the wheels' null direction, and the "
        "body-torque error",
    }
    for f in metrics["figures"]:
        stem = f.removesuffix(".png")
        key, _, scen = stem.rpartition("_") if stem != "isolability" else (stem, "", "")
        cap = captions.get(key, stem) + (f" (Scenario {scen})" if scen else "")
        lines += [f"![{cap}]({f})", ""]
    lines += [
        "Every run's raw estimates (`runs/<label>/estimates.npz`, the `mirrorfdi observe` "
        "format), truth (`truth.npz`: x, eta, fa, fs, u, fault windows) and metrics "
        "(`metrics.json`) are in `runs/`; `metrics.json` here holds everything above.",
        "",
    ]
    return "\n".join(lines)


def _other_methods_targets(metrics) -> list[str]:
    """The targets (but the MD / GD ratios) met by each other method on the same runs."""
    from ...metrics import markdown_table

    others = metrics.get("targets_other_methods") or {}
    if not others:
        return []

    def cell(value, met):
        return f"{_num(value)} {'met' if met else '**not met**'}"

    header = ["target", "limit"] + [
        f"{m.upper()} {c}" for m in others for c in ("no noise", "noise")
    ]
    first = next(iter(others.values()))
    rows = []
    for i, row in enumerate(first):
        cells = [row["what"], f"{row['rule']} {row['limit']:g}"]
        for m in others:
            r = others[m][i]
            cells += [cell(r["clean"], r["clean_met"]), cell(r["noise_median"], r["noise_met"])]
        rows.append(cells)
    met = ", ".join(
        f"{m.upper()} {sum(r['clean_met'] for r in rows_m)} / {sum(r['noise_met'] for r in rows_m)}"
        for m, rows_m in others.items()
    )
    return [
        "The same targets for the other methods, on the same runs (met of "
        f"{len(first)} without / with noise: {met}):",
        "",
        markdown_table(header, rows),
        "",
    ]


def _healthy_alarms_elsewhere(metrics) -> str:
    """The other methods' alarms on the healthy wheels in the same run (B, no noise): an
    alarm they share with MD points at the scenario, not at MD's estimator."""
    healthy = {f"wheel {i + 1}" for i in HEALTHY_WHEELS}
    parts = []
    for key, run in metrics["runs"].items():
        method = key.removeprefix("B-")
        if not key.startswith("B-") or method == "md" or "-" in method:
            continue
        hits = [e for e in run["events"] if e["channel"] in healthy]
        said = ", ".join(f"{e['channel']} at {e['detected_at']:.2f} s" for e in hits)
        parts.append(f"{method.upper()} {said or 'none'}")
    return f" The other methods on the same run: {'; '.join(parts)}." if parts else ""


def _target_notes(metrics) -> list[str]:
    """Where each missed target is missed, on the run without noise."""
    v = metrics["target_values_per_run"]["B-md"]
    notes = []
    for row in metrics["targets"]:
        if row["clean_met"]:
            continue
        key = row["target"]
        if key == "healthy_wheel_alarms":
            times = "; ".join(_after_event(x) for x in v["healthy_wheel_alarms_at_s"])
            notes.append(f"- {row['what']}: raised at {times}.{_healthy_alarms_elsewhere(metrics)}")
        elif key == "actuator_rmse_md_over_gd" and "actuator_error_share_md" in v:
            notes.append(
                f"- {row['what']}: {_num(v[key])} against {row['rule']} "
                f"{row['limit']:g}. {_concentration(v)}"
            )
        elif key + "_at_s" in v:
            at = _after_event(v[key + "_at_s"])
            torque = ""
            if key + "_torque_rms" in v:
                torque = (
                    f", when the wheel's commanded torque, averaged over "
                    f"{DECISIONS['eta_smooth_s']:g} s as the ratio does, had an RMS of "
                    f"{_num(v[key + '_torque_rms'], 1e3, '.2g')} mN m over the "
                    f"{DECISIONS['eta_window_s']:g} s window (median over the target's "
                    f"samples: {_num(v[key + '_torque_rms_median'], 1e3, '.2g')} mN m)"
                )
            notes.append(
                f"- {row['what']}: {_num(v[key])}, worst at {at}{torque}"
                f"{_outside_band(v, metrics.get('target_values_other_methods_B_clean'), key)}."
            )
        else:
            notes.append(f"- {row['what']}: {_num(v[key])} against {row['rule']} {row['limit']:g}.")
    if not notes:
        return []
    head = "Where the targets are missed (Scenario B, MD, no noise):"
    yaw_missed = any(
        row["target"] == "yaw_peak_after_5s" and not row["clean_met"] for row in metrics["targets"]
    )
    if yaw_missed and v.get("yaw_peak_after_5s_at_s", np.inf) < FIRST_FAULT_S:
        tail = (
            "The healthy yaw sensor estimate stays within "
            f"{_num(v['yaw_peak_after_20s'], 1e3, '.2g')} mrad after 20 s: its peak is the "
            "observer's initial yaw error, absorbed as a yaw "
            '"bias" and leaking away at sigma_s; a constant yaw-sensor bias and a yaw '
            "offset give the same outputs (docs/geometry.md), so only the leak removes it."
        )
        return [head, "", *notes, "", tail, ""]
    return [head, "", *notes, ""]


def _outside_band(v: dict, others: dict | None, key: str) -> str:
    """How long an eta target's estimate was out of its band on the run without noise: MD's
    ``v`` and the ``others`` methods' values on the same run."""
    if key + "_outside_band_s" not in v:
        return ""
    elsewhere = ", ".join(
        f"{m.upper()} {_num(o[key + '_outside_band_s'], 1, '.2g')} s"
        for m, o in (others or {}).items()
        if key + "_outside_band_s" in o
    )
    return (
        f"; out of the {ETA_BAND:g} band for {_num(v[key + '_outside_band_s'], 1, '.2g')} s "
        f"of the target's {_num(v[key + '_span_s'], 1, '.3g')} s"
        + (f" ({elsewhere} on the same run)" if elsewhere else "")
    )


def _concentration(v) -> str:
    """Where MD's actuator-fault error concentrates, from `_actuator_error_concentration`."""
    start = v["actuator_error_worst_interval_from_s"]
    n = v["actuator_error_worst_interval_saturated_wheels"]
    saturated = f" (the commands of {n} wheels reach the torque limit in it)" if n else ""
    return (
        f"{_num(v['actuator_error_share_md'], 100, '.0f')} % of MD's squared actuator-fault "
        f"error (of GD's: {_num(v['actuator_error_share_gd'], 100, '.0f')} %) falls in the "
        f"{WORST_INTERVAL_S:g} s from {_after_event(start)}{saturated}; outside it MD's RMSE "
        f"is {_num(v['actuator_rmse_md_over_gd_outside_it'], 1, '.2f')} times GD's."
    )


def _body_torque_note(v) -> str:
    """Why the state errors differ: the state sees the actuator-fault error only through
    the body torque, and not along the wheels' null direction."""
    ratio = v.get("body_torque_ratio")
    if ratio is None:
        return ""
    return (
        " The state sees the actuator-fault error only through the body torque "
        f"A (fa_hat - fa), and there MD's is {_num(ratio, 1, '.2f')} times GD's (after 5 s); "
        "of the squared error per wheel, the part along the wheels' null direction, which "
        f"moves nothing, is {_num(v['gd_null_direction_share'], 100, '.0f')} % for GD and "
        f"{_num(v['md_null_direction_share'], 100, '.0f')} % for MD."
    )


def _claim_notes(metrics) -> list[str]:
    notes = []
    for c in metrics["claims"]:
        if c["holds"]:
            continue
        v, where = c["values"], f"Scenario {c['scenario']} ({c['condition']})"
        if c["claim"].startswith("similar"):
            side = "lower" if v["ratio"] is not None and v["ratio"] < 1 else "higher"
            notes.append(
                f"- {where}: MD's attitude error is {_num(v['ratio'], 1, '.2f')} times GD's, "
                f"{side} than the band that would count as similar (on the rates, which "
                f"the rule leaves out, {_num(v['rate_ratio'], 1, '.2f')} times)."
                + _body_torque_note(v)
            )
        elif c["claim"].startswith("MD estimates"):
            bad = [
                name
                for name, (a, b) in {
                    "actuator-fault RMSE": (v["md_rmse"], v["gd_rmse"]),
                    "eta error": (v["md_eta_error"], v["gd_eta_error"]),
                }.items()
                if not a < b
            ]
            note = f"- {where}: MD is not below GD on {' and '.join(bad)}."
            shared = metrics.get("shared_features_B_clean")
            if c["scenario"] == "B" and shared and "actuator-fault RMSE" in bad:
                ratio = shared["md"]["actuator_fault_rmse"] / shared["gd"]["actuator_fault_rmse"]
                note += (
                    " With each wheel on its own torque GD moves along the wheels' null "
                    "direction too; with the actuator features shared by every wheel, as in "
                    f"the paper, MD's actuator-fault RMSE on B without noise is "
                    f"{_num(ratio, 1, '.2f')} times GD's (see why GD spreads a one-wheel "
                    "fault, below)."
                )
            if c["scenario"] == "B" and c["condition"] == "clean":
                v_b = metrics["target_values_per_run"].get("B-md", {})
                if "actuator_error_share_md" in v_b and "actuator-fault RMSE" in bad:
                    note += " Where MD's error concentrates: see the targets above."
            notes.append(note)
        else:
            why = []
            if not _in_healthy_band(v["md"]):
                why.append(f"above {HEALTHY_SENSOR_BAND * 1e3:g} mrad")
            if not _below(v["md"], v["gd"]):
                why.append(f"not below GD's {_num(v['gd'], 1e3, '.2f')} mrad")
            notes.append(
                f"- {where}: MD's peak {_num(v['md'], 1e3, '.2f')} mrad, at "
                f"{_after_event(v['md_peak_at_s'])}, is {' and '.join(why)}; "
                f"after 20 s MD stays within {_num(v['md_after_20s'], 1e3, '.2f')} mrad and GD "
                f"within {_num(v['gd_after_20s'], 1e3, '.2f')} mrad."
            )
    return (["Why a claim does not hold:", "", *notes, ""]) if notes else []
