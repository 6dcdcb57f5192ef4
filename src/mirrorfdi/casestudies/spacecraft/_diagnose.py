r"""The diagnosis of recorded spacecraft telemetry (`mirrorfdi diagnose`, docs/decisions.md).

The file is read and checked (`_telemetry`); with the wheels' tachometer speeds the
estimators run on the body carrying spinning wheels, the measured momentum a known input
(`Spacecraft(measured_wheel_speeds=True)`), and without them on the model without wheel
momentum, which the report says. The estimator starts on the file's first sample. Decision
thresholds come from a `mirrorfdi reproduce` metrics.json, or from fault-free runs that
match the file (`_calibration`), which the report describes.
"""

import dataclasses
import json
import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..._core.errors import DivergenceError
from ._calibration import (
    WHEEL_SOURCES,
    WHEEL_SPEED_GRID,
    CalibrationPlan,
    calibrate,
    noise_grid,
    start_calibration_runs,
)
from ._diagnosis_report import diagnosis_report
from ._reproduce import (
    DECISIONS,
    ETA_SETTINGS,
    EXCITATION_SETTINGS,
    METHODS,
    NOISE_STD,
    SAVED_ESTIMATES,
    channels,
    decide,
    evaluate,
    method_observer,
)
from ._telemetry import (
    WHEEL_SPEED,
    control_period,
    noise_level,
    rpm,
    torque_balance_scatter,
    wheel_speed_effectiveness,
    wheel_torque_balance,
)

#: Calibration runs when none is asked for: the plant's differences from the model (a
#: random direction for each) move the fault-free peaks more than the noise does.
CALIBRATION_RUNS = 6
#: The observer's contraction rate along the file, as a share of its design rate, below
#: which its gain is designed again along the file's own samples.
MIN_CONTRACTION_SHARE = 0.5
#: s: a sample interval longer than this is integrated in several (the estimators' steps,
#: `TELEMETRY_OBSERVER` ``substeps`` RK4 steps each, stay those of 100 Hz telemetry: at 20
#: Hz with one, MD diverged on a nominal file after 9 s).
MAX_SAMPLE_STEP = 0.01
#: MD's and GD's integration on telemetry: the dual form, with as many RK4 steps per (at most)
#: 10 ms sample as the sensor law's stiffness asks, h times its rate at most 1, and at least
#: 2 (`AdaptiveObserver`'s ``step_share``): 2 on a fault-free file, 8 or 9 where a sensor
#: fault is active (its rate is then about 800 1/s). Chosen by benchmarks/telemetry_steps.py
#: on the nominal run, Scenarios A and B and the 8 random tuning scenarios: the fewest steps
#: whose worst difference from a 32-step integration, in fa_hat or fs_hat, is at most that of
#: the 8 fixed steps used before (2.8 % of the estimator's own RMSE against the true faults),
#: at 3.8 steps per sample on average against 8. On 8 held-out random scenarios: 3.4 % (in
#: fa_hat, falling with the floor, not with the share: 0.67 % with a floor of 3; saturated
#: torques make the actuator law oscillate, which the count does not look at) against 0.77 %
#: (docs/adaptation.md). Fixed steps of 10 and 5 ms diverge on Scenario B; 2.5 ms leaves
#: 0.39 mrad in fs_hat.
TELEMETRY_OBSERVER = {"dual": True, "substeps": 2, "step_share": 1.0}
#: The torque balance's scatter beyond what the rates' noise explains is taken as real
#: when above this many times that, plus 0.01 mN m (`torque_balance_scatter`); then a
#: lag-one correlation below -0.25 (-0.5 for white noise, measured -0.49 to -0.51 with
#: tachometer noise and 0.1 rpm steps; 0.01 to 0.06 for a 100 Hz loop in 20 Hz telemetry)
#: makes it the tachometers' noise, and otherwise a loop faster than the telemetry.
SCATTER_SIGNIFICANT = 2.0
SCATTER_FLOOR = 1e-5  # N m
NOISE_LAG1 = -0.25
#: The tachometers decide for the wheels while their calibrated wheel threshold is at most
#: this many times the estimator's: what the plant does beyond the calibration's
#: differences from the model (friction, flexible modes, another inertia) enters the
#: estimator's eta_hat but not a wheel's own torque balance. Noisy tachometers lose: with
#: 0.1 rad/s of noise on them their threshold was 7.2 against the estimator's 0.26.
TACHOMETER_PREFERENCE = 2.0
#: What estimates.npz holds besides `SAVED_ESTIMATES` when the file has wheel speeds.
WHEEL_SPEED_ESTIMATES = ("eta_hat_observer", "eta_hat_wheel_speed", "fa_wheel_speed")
#: The wheel decisions rest on the tachometers only while the wheels' torque balance with
#: the model's wheel inertia holds on the file: the healthiest wheel's median ratio of
#: delivered to commanded torque within 10 % of 1 (`wheel_torque_balance`).
WHEEL_BALANCE_TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class _Estimator:
    """How the file is observed: the model, its inputs, and the observer's settings."""

    model: object
    method: str
    trained: Path | None
    measurement_std: np.ndarray  # (6,) rad, rad/s: the Kalman filters' R
    design: object = None  # a ContractionDesign replacing the case study's, or None
    # the method's observer, built once (loading the learned features) for every record
    _built: dict = dataclasses.field(default_factory=dict, init=False, compare=False, repr=False)

    def inputs(self, u, speeds):
        return u if speeds is None else np.concatenate([u, speeds], axis=1)

    def observer(self, y0):
        if "observer" not in self._built:
            settings = TELEMETRY_OBSERVER if self.method in ("md", "gd") else {}
            self._built["observer"] = method_observer(
                self.model, self.method, self.trained, **settings
            )
        obs = self._built["observer"]
        if self.design is not None:
            obs = eqx.tree_at(
                lambda o: (o.gain, o.metric),
                obs,
                (jnp.asarray(self.design.gain), jnp.asarray(self.design.metric)),
            )
        # the estimate starts on the first sample: attitude and rates are all measured
        obs = eqx.tree_at(lambda o: o.x_hat0, obs, jnp.asarray(y0, dtype=float))
        if self.method in ("ekf", "ukf"):
            # never below the variance the filters were tuned with
            r = np.maximum(self.measurement_std, NOISE_STD) ** 2
            obs = eqx.tree_at(lambda o: o.R, obs, jnp.asarray(r))
        return obs

    def observe(self, t, y, u, speeds):
        """The estimates, eta_hat and the excitation it divides by, on one record."""
        from ...decisions import effectiveness, excitation
        from ...observers import observe_telemetry

        complete = np.isfinite(y).all(axis=1)
        obs = self.observer(y[int(np.argmax(complete))])
        # integration steps no longer than at 100 Hz, where every setting was checked
        substeps = max(1, math.ceil(float(t[1] - t[0]) / MAX_SAMPLE_STEP - 1e-9))
        try:
            run = observe_telemetry(
                self.model, obs, t, y, self.inputs(u, speeds), substeps=substeps
            )
            run = run.raise_if_diverged()
        except DivergenceError as err:
            raise DivergenceError(
                f"{err} Check the telemetry's units: t in s, angles in rad, rates in rad/s, "
                "torques in N m, wheel speeds in rad/s."
            ) from err
        a = run.arrays()
        torque = np.asarray(run.u)[:, :4]
        a["eta_hat"] = effectiveness(a["t"], torque, a["fa_hat"], **ETA_SETTINGS)
        # what each eta_hat had to go on: a loss changes the torque by (1 - eta) times this
        a["excitation"] = excitation(a["t"], torque, **EXCITATION_SETTINGS)
        a["eta_hat_observer"] = a["eta_hat"]
        if speeds is not None:
            eta, fa = wheel_speed_effectiveness(self.model, t, y, u, speeds)
            a["eta_hat_wheel_speed"], a["fa_wheel_speed"] = eta, fa
        return a


def _contraction_along(model, t, y, v, every_s: float = 0.5):
    """The case-study design's contraction rate (1/s) at samples of the file, every
    ``every_s`` (the estimate's Jacobian there, with the measured inputs)."""
    from ...observers import contraction_rates
    from . import observer_design

    design = observer_design()
    step = max(1, round(every_s / float(t[1] - t[0])))
    ok = (np.isfinite(y).all(axis=1) & np.isfinite(v).all(axis=1))[::step]
    xs, vs = y[::step][ok], v[::step][ok]
    return design, xs, vs, contraction_rates(model, design.metric, design.gain, xs, vs)


def _truth_from(path: Path | None, tel, n_states: int):
    """The file's own truth, or that of a ``--truth`` file (a truth.npz of `mirrorfdi
    simulate`), on the telemetry's samples; the states cut to the model's."""
    from ...diagnosis import load_truth

    truth = tel.truth if path is None else load_truth(path, tel.t, states=True)
    if truth is None:
        return None
    return {k: v for k, v in truth.items() if k != "t"} | {"x": truth["x"][:, :n_states]}


def _thresholds_from_file(path: Path, method: str, names) -> np.ndarray:
    try:
        saved = json.loads(Path(path).read_text())["thresholds"][method]["threshold"]
        return np.array([saved[n] for n in names])
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise ValueError(
            f"{path} has no thresholds for method {method!r} and channels {names} "
            f"(expected a metrics.json written by mirrorfdi reproduce): {err!r}"
        ) from err


def diagnose(
    path: Path,
    out: Path,
    *,
    method: str = "md",
    thresholds: Path | None = None,
    calibration_runs: int = CALIBRATION_RUNS,
    noise_std: float | None = None,
    control_rate: float | None = None,
    truth: Path | None = None,
    calibration_cache: Path | None = None,
    wheel_decisions: str = "auto",
    trained: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Estimators, decisions and report on recorded telemetry (`_telemetry.read` formats).

    Thresholds come from a ``mirrorfdi reproduce`` metrics.json (``thresholds``), or are
    calibrated on ``calibration_runs`` fault-free runs that match the file
    (`CalibrationPlan`): its rate and length, its noise (estimated from the file unless
    ``noise_std`` gives it, rad and rad/s), its control rate (Hz; read off the held
    commands unless ``control_rate`` gives it), its wheel-speed range, and a plant that
    differs from the model by `PLANT_TOLERANCE`. ``calibration_cache``: a folder where
    calibrations are kept and found again. ``truth``: a truth.npz of `mirrorfdi simulate`
    on the file's samples, to score the diagnosis against. ``wheel_decisions``: ``"auto"``
    bases the wheel decisions on the tachometers when the file has wheel speeds and their
    torque balance holds, ``"observer"`` always on the estimator.
    """
    from ...diagnosis import (
        fault_activity,
        figure_png,
        import_figures_and_decisions,
        observation_threads,
        write_diagnosis,
    )
    from . import DT, OBSERVER_RATE, Spacecraft, control_steps
    from ._telemetry import read

    say = progress or (lambda _msg: None)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: expected one of {', '.join(METHODS)}.")
    if calibration_runs < 1:
        raise ValueError(f"calibration_runs must be at least 1, got {calibration_runs}.")
    if noise_std is not None and not noise_std >= 0:
        raise ValueError(f"noise_std must be >= 0 (rad, rad/s), got {noise_std!r}.")
    if wheel_decisions not in ("auto", "observer"):
        raise ValueError(
            f"unknown wheel_decisions {wheel_decisions!r}: expected 'auto' or 'observer'."
        )
    if control_rate is not None and not control_rate > 0:
        raise ValueError(f"control_rate must be positive (Hz), got {control_rate!r}.")
    if Path(path).name == "truth.npz":
        raise ValueError(
            f"{path} holds the truth of a simulated run, not telemetry: diagnose the "
            "telemetry.csv beside it, with --truth pointing at this file."
        )
    base = Spacecraft()
    tel = read(path, base)
    speeds = tel.signals.get(WHEEL_SPEED)
    step = tel.sample_step
    every = round(step / DT)
    if every < 1 or abs(every * DT - step) > 1e-6 * step:
        raise ValueError(
            f"telemetry {path} is sampled every {step:.9g} s; the case study needs a whole "
            f"multiple of its {DT:g} s step to calibrate at the same rate."
        )
    span = float(tel.t[-1] - tel.t[0])
    if span <= DECISIONS["arm_after_s"]:
        raise ValueError(
            f"telemetry {path} is too short: its {len(tel.t)} rows span {span:.6g} s, and "
            f"alarms are armed only after the first {DECISIONS['arm_after_s']:g} s (the "
            "observer's start transient); a diagnosis needs a longer file."
        )
    attitude = np.abs(tel.y[:, :3])
    if np.nanmax(attitude) > np.pi + 0.1:  # a margin for noise around a wrapped angle
        k = int(np.nanargmax(attitude.max(axis=1)))
        raise ValueError(
            f"telemetry {path}: an attitude of {np.nanmax(attitude):.4g} at t = {tel.t[k]:.6g} s "
            "is beyond pi rad; the angles must be in rad (degrees?)."
        )
    model = base if speeds is None else Spacecraft(measured_wheel_speeds=True)
    names, _ = channels(model)
    true = _truth_from(truth, tel, model.n_states)

    # what the file says of itself, which the calibration matches
    estimated = noise_level(tel.y)
    noise = (noise_std, noise_std) if noise_std is not None else estimated
    period, period_fit = control_period(tel.u)
    control_every = every * period
    if control_rate is not None:
        control_every = control_steps(control_rate)
    speed_max, speed_noise, balance_scatter, loop = None, 0.0, None, None
    if speeds is not None:
        speed_max = WHEEL_SPEED_GRID * math.ceil(np.nanmax(np.abs(speeds)) / WHEEL_SPEED_GRID)
        # what the torque balance's scatter says of the tachometers and of the loop
        balance_scatter = torque_balance_scatter(model, tel.t, tel.y, tel.u, speeds, noise[1])
        excess = balance_scatter["excess"]
        if excess > SCATTER_SIGNIFICANT * balance_scatter["predicted"] + SCATTER_FLOOR:
            if balance_scatter["lag1"] < NOISE_LAG1:  # white noise on the tachometers
                speed_noise = noise_grid(
                    excess * step / (float(model.wheel_inertia) * math.sqrt(2.0))
                )
            elif period == 1 and control_rate is None:  # a command that changes within
                loop = "faster than the telemetry"
                control_every = 1
    est = _Estimator(
        model=model,
        method=method,
        trained=trained,
        measurement_std=np.repeat(np.asarray(noise, dtype=float), 3),
    )
    plan = None
    if thresholds is None:
        plan = CalibrationPlan(
            n_samples=len(tel.t),
            every=every,
            control_every=control_every,
            attitude_noise=noise_std if noise_std is not None else noise_grid(estimated[0]),
            rate_noise=noise_std if noise_std is not None else noise_grid(estimated[1]),
            wheel_speed_max=speed_max,
            runs=calibration_runs,
            wheel_speed_noise=speed_noise,
        )
    threshold = None
    if thresholds is not None:  # read before any observation, to refuse a wrong file first
        threshold = _thresholds_from_file(thresholds, method, names)

    def estimates_figure(r):
        from ...plots import estimates_plot

        return estimates_plot(
            model,
            r,
            true,
            eta_hat=r["eta_hat"],
            scale=180 / math.pi,
            unit="deg",
            input_unit="N m",
            title=f"diagnosis of {Path(path).name} ({method.upper()})",
        )

    calibrations, cached, figures = {}, False, {}
    # a thread that only waits: the calibration's records are observed in the pool
    with ThreadPoolExecutor(observation_threads()) as pool, ThreadPoolExecutor(1) as waiting:
        # the calibration runs are simulated while the observer is checked and built
        simulations = start_calibration_runs(plan, est.method, est.trained, calibration_cache, pool)
        waiting.submit(import_figures_and_decisions)  # while this thread checks and traces
        try:
            contraction = None
            if method in ("md", "gd"):
                design, xs, vs, rates = _contraction_along(
                    model, tel.t, tel.y, est.inputs(tel.u, speeds)
                )
                contraction = {"design_rate": OBSERVER_RATE, "min_along_file": float(rates.min())}
                if rates.min() < MIN_CONTRACTION_SHARE * OBSERVER_RATE:
                    from ..._core.compilation import design_cache_dir
                    from ...observers import design_observer_gain

                    say("designing the observer's gain along the file (its wheels spin fast)")
                    redesign = design_observer_gain(
                        model, xs, vs, rate=OBSERVER_RATE, cache=design_cache_dir()
                    )
                    est = dataclasses.replace(est, design=redesign)
                    contraction["redesigned_min_along_file"] = redesign.achieved_rate
            out.mkdir(parents=True, exist_ok=True)
            est.observer(tel.y[0])  # its observer built here once, not by two threads at once
            calibrating = None
            if plan is not None:
                calibrating = waiting.submit(
                    calibrate, est, plan, calibration_cache, say, pool, simulations
                )
            # The file is observed in this thread, at once: its observer's program is traced
            # while the pool still runs the simulations, which leave the interpreter free.
            say(f"observing {len(tel.t)} samples every {step:g} s ({method})")
            r = est.observe(tel.t, tel.y, tel.u, speeds)
        except BaseException:
            for f in simulations or ():  # what has not started is not needed any more
                f.cancel()
            raise
        if speeds is None:  # its eta_hat is final: drawn while the calibration is observed
            figures["estimates.png"] = figure_png(estimates_figure(r))
        if calibrating is not None:
            calibrations, cached = calibrating.result()
    balance = None
    tachometers = False  # may the wheel decisions rest on the wheel speeds?
    if speeds is not None:
        balance = wheel_torque_balance(tel.t, r["eta_hat_wheel_speed"], r["excitation"])
        balance = balance if np.isfinite(balance) else None  # no wheel reached the gate
        tachometers = (
            wheel_decisions == "auto"
            and balance is not None
            and abs(balance - 1.0) <= WHEEL_BALANCE_TOLERANCE
        )
    if thresholds is not None:
        threshold_source = str(thresholds)
        source = "wheel speeds" if tachometers else "observer"
    else:
        # the tachometers decide for the wheels unless the estimator tells a change of
        # effectiveness much better (noisy tachometers)
        source = "observer"
        if tachometers and (
            calibrations["wheel speeds"].threshold[0]
            <= TACHOMETER_PREFERENCE * calibrations["observer"].threshold[0]
        ):
            source = "wheel speeds"
        threshold = calibrations[source].threshold
        threshold_source = f"calibrated on {calibration_runs} fault-free runs that match the file"
    calibration = calibrations.get(source)
    if speeds is not None:
        r["eta_hat"] = r[WHEEL_SOURCES[source]]
    det = decide(r, threshold, model)
    saved = SAVED_ESTIMATES + (WHEEL_SPEED_ESTIMATES if speeds is not None else ())
    wheels = list(model.actuator_fault_names)

    def event_json(e):
        """The event, and for a wheel the torque RMS its eta_hat had when the alarm rose."""
        k = int(np.searchsorted(r["t"], e.detected_at))
        torque = (
            float(r["excitation"][k, wheels.index(e.channel)]) if e.kind == "actuator" else None
        )
        return {**e.to_json(), "torque_rms_at_detection_N_m": torque}

    alarm_any = det.alarm.any(axis=0)
    model_info = {
        "wheel_speeds": speeds is not None,
        "wheel_speed_max_rpm": None if speeds is None else float(rpm(np.nanmax(np.abs(speeds)))),
        "noise_estimated": {"attitude_rad": estimated[0], "rate_rad_s": estimated[1]},
        "noise_used": {"attitude_rad": noise[0], "rate_rad_s": noise[1]},
        "noise_source": "given" if noise_std is not None else "estimated from the file",
        "control_period_samples": period,
        "control_period_fit": period_fit,
        "control_rate_hz": 1.0 / (control_every * DT),
        "control_rate_source": "given"
        if control_rate is not None
        else "read off the wheels' torque balance"
        if loop is not None
        else "read off the commands",
        "torque_balance_scatter": balance_scatter,
        "wheel_speed_noise_rad_s": speed_noise,
        "contraction": contraction,
        "wheel_decisions": source,
        "wheel_thresholds": {
            k: float(c.threshold[0]) for k, c in calibrations.items()
        },  # one for the four wheels
        "wheel_decisions_asked": wheel_decisions,
        "wheel_torque_balance": balance,
        "wheel_balance_tolerance": WHEEL_BALANCE_TOLERANCE,
    }
    result = {
        "telemetry": str(path),
        "samples": len(tel.t),
        "sample_step_s": step,
        "sample_rate_hz": 1.0 / step,
        "missing_samples": int(r["missing"].sum()),
        "input": tel.input_kind,
        "method": method,
        "model": model_info,
        "decisions": DECISIONS,
        "thresholds": dict(zip(names, np.asarray(threshold).tolist())),
        "threshold_source": threshold_source,
        "calibration_plan": None if plan is None else plan.to_json(),
        "calibration_cached": cached,
        "calibration": None if calibration is None else calibration.to_json(names),
        "events": [event_json(e) for e in det.events],
        "isolated": [n for n, on in zip(names, alarm_any) if on],
        "first_alarm_s": det.first_alarm_s(),
        "metrics": None,
    }
    if "estimates.png" not in figures:  # with the eta_hat of the wheel decisions' source
        figures["estimates.png"] = estimates_figure(r)
    active = fault_activity(true, det.alarm.shape)
    if true is not None:
        # the metrics of a reproduced run: the same evaluation, on the file's truth
        n = model.n_actuator_faults
        active_runs = {"fa_active": active[:, :n], "fs_active": active[:, n:]}
        result["metrics"] = evaluate({**r, **true, **active_runs}, det, model)
    from ...plots import event_timeline_plot

    figures["events.png"] = event_timeline_plot(
        r["t"], {method.upper(): det.alarm}, active, names, title=f"alarms: {Path(path).name}"
    )
    report = diagnosis_report(path, tel, result, model_info, plan, threshold, names, step)
    report += "".join(f"![{f}]({f})\n" for f in figures)
    write_diagnosis(out, result, {k: r[k] for k in saved}, figures, report)
    return result
