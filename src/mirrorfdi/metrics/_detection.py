r"""How well alarms matched the faults of a run whose truth is known (docs/decisions.md).

A *fault window* is a maximal interval where a channel is faulty. It is *detected* when the
channel's alarm is on at some sample in $[a, b + g]$ (``grace`` $g$ allows for the estimate's
lag), with delay = first such alarm time $- a$ (0 if the alarm was already on); otherwise
it is *missed*. An event whose detection time lies in no channel window $[a, b + g]$ is a
*false alarm*; the false-alarm rate pools every channel's false alarms over its own healthy
time (outside its windows $[a, b + g]$), per hour. The isolation confusion matrix gives,
for each faulty channel (row), the fraction of its faulty time during which each channel
(column) was in alarm; the row ``"healthy"`` does the same over the time when no channel
is faulty.
"""

import numpy as np

from .._core.errors import ShapeError
from ..decisions import fault_windows


def detection_metrics(
    t,
    *,
    alarm,
    active,
    channels: tuple[str, ...],
    events=(),
    grace: float = 0.0,
) -> dict:
    """Per channel ``{"windows", "detected", "missed", "delays_s", "max_delay_s",
    "false_alarms", "alarm_time_healthy_s", "healthy_time_s"}``; totals (with
    ``"false_alarms_per_healthy_hour"``, per hour of healthy channel time); and
    ``"confusion"`` as ``{row: {column: fraction}}``. ``alarm`` and ``active`` are boolean
    (N, c); ``events`` are `mirrorfdi.decisions.Event` of the same channels."""
    t = np.asarray(t, dtype=float)
    alarm, active = np.asarray(alarm, dtype=bool), np.asarray(active, dtype=bool)
    if alarm.shape != active.shape or alarm.shape != (t.shape[0], len(channels)):
        raise ShapeError(
            f"expected alarm and active of shape ({t.shape[0]}, {len(channels)}); got "
            f"{alarm.shape} and {active.shape}."
        )
    dt = float(np.mean(np.diff(t))) if len(t) > 1 else 0.0
    per = {}
    for j, name in enumerate(channels):
        windows = fault_windows(t, active[:, j])
        delays = []
        for a, b in windows:
            inside = (t >= a) & (t <= b + grace) & alarm[:, j]
            if inside.any():
                delays.append(float(t[np.flatnonzero(inside)[0]] - a))
        false = [
            e
            for e in events
            if e.channel == name and not any(a <= e.detected_at <= b + grace for a, b in windows)
        ]
        per[name] = {
            "windows": [list(w) for w in windows],
            "detected": len(delays),
            "missed": len(windows) - len(delays),
            "delays_s": delays,
            "max_delay_s": max(delays) if delays else None,
            "false_alarms": len(false),
            "false_alarm_times_s": [e.detected_at for e in false],
            "alarm_time_healthy_s": float((alarm[:, j] & ~active[:, j]).sum() * dt),
            "healthy_time_s": float(
                (~np.any([(t >= a) & (t <= b + grace) for a, b in windows], axis=0)).sum() * dt
                if windows
                else len(t) * dt
            ),
        }
    healthy = ~active.any(axis=1)
    rows = {name: active[:, j] for j, name in enumerate(channels)} | {"healthy": healthy}
    confusion = {
        row: {
            col: (float(alarm[on, k].mean()) if on.any() else None)
            for k, col in enumerate(channels)
        }
        for row, on in rows.items()
    }
    healthy_hours = sum(m["healthy_time_s"] for m in per.values()) / 3600.0
    n_false = sum(m["false_alarms"] for m in per.values())
    return {
        "channels": per,
        "faults": sum(len(m["windows"]) for m in per.values()),
        "detected": sum(m["detected"] for m in per.values()),
        "missed": sum(m["missed"] for m in per.values()),
        "false_alarms": n_false,
        "false_alarms_per_healthy_hour": (n_false / healthy_hours) if healthy_hours else None,
        "confusion": confusion,
        "grace_s": grace,
    }
