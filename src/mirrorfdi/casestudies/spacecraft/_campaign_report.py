"""What a campaign writes when its runs are stored: ``summary.json``, ``summary.md`` (the
metric distributions per method; the false-alarm and missed-detection rates with their 95 %
intervals; the operating curve), ``distributions.png`` and ``operating.png``. Everything is
computed from the stored rows: nothing is run again."""

import json
from pathlib import Path

import numpy as np

from ._campaign import RUN_METRICS


def _interval(r, scale=1.0, digits=3):
    if r["rate"] is None:
        return "-"
    lo, hi = r["interval"]
    return f"{scale * r['rate']:.{digits}g} ({scale * lo:.{digits}g} to {scale * hi:.{digits}g})"


def _rates_table(rates: dict) -> str:
    from ...metrics import markdown_table

    rows = []
    for m, r in rates.items():
        fa, per_h = r["runs_with_false_alarm"], r["false_alarms_per_hour"]
        miss = r["missed_detection"]
        rows.append(
            [
                m.upper(),
                f"{fa['k']} / {fa['n']}: " + _interval(fa, 100, 3) + " %",
                f"{per_h['k']} in {per_h['healthy_hours']:.1f} h: " + _interval(per_h),
                f"{miss['k']} / {miss['n']}: " + _interval(miss, 100, 3) + " %",
            ]
        )
    header = [
        "method",
        "runs with a false alarm",
        "false alarms per channel-hour",
        "fault windows missed",
    ]
    return markdown_table(header, rows)


def _curve_table(rates: dict) -> str:
    from ...metrics import markdown_table

    shown = [0.5, 1.0, 2.0, 5.0]
    rows = []
    for m, r in rates.items():
        c = r["operating_curve"]
        scale = np.asarray(c["scale"])
        cells = []
        for s in shown:
            i = int(np.argmin(np.abs(scale - s)))
            cells.append(
                f"{100 * c['detection_rate'][i]:.1f} % at {c['false_alarms_per_hour'][i]:.3g}/h"
            )
        rows.append([m.upper()] + cells)
    return markdown_table(["method"] + [f"thresholds x {s:g}" for s in shown], rows)


def write_summary(
    out: Path, rows: list[dict], settings: dict, thresholds: dict, names, *, execution: dict
) -> dict:
    """Write the campaign's summary files into ``out`` from its stored fault rows; return the
    summary (as in summary.json)."""
    from ...campaign import detection_rates, distribution_plot, operating_plot, summarise
    from ...metrics import markdown_table

    methods = settings["methods"]
    runs = settings["runs"]
    kept = [r for r in rows if not r["diverged"]]
    keys = [k for k, _, _ in RUN_METRICS]
    rates = detection_rates(kept, names, {m: c.threshold for m, c in thresholds.items()})
    summary = {
        "settings": settings,
        "thresholds": {m: c.to_json(names) for m, c in thresholds.items()},
        "runs": runs,
        "divergences": {m: sum(r["method"] == m and r["diverged"] for r in rows) for m in methods},
        "metrics": summarise(kept, keys),
        "rates": rates,
        **execution,
    }
    header = ["method", "metric", "n", "median", "p10", "p90", "max"]
    table = []
    for m in methods:
        for key, label, scale in RUN_METRICS:
            v = summary["metrics"].get(m, {}).get(key)
            if v is None:
                continue
            table.append(
                [m.upper(), label, v["n"]]
                + [None if v[q] is None else v[q] * scale for q in ("median", "p10", "p90", "max")]
            )
    mismatch = settings["mismatch"]
    text = [
        f"# Campaign: {runs} runs, methods {', '.join(m.upper() for m in methods)}",
        "",
        f"Seed {settings['seed']}, horizon {settings['horizon_s']:g} s, noise "
        f"{settings['noise_std']:g}, model mismatch {'on' if mismatch else 'off'}; thresholds "
        f"from {settings['calibration_runs']} fault-free runs per method. Divergences: "
        + ", ".join(f"{m.upper()} {n}" for m, n in summary["divergences"].items())
        + ".",
        "",
        markdown_table(header, table),
        "![distributions](distributions.png)",
        "",
        "## False alarms and missed detections",
        "",
        "At the calibrated thresholds, with exact 95 % intervals (Clopper-Pearson for shares, "
        "Garwood for rates). Runs are independent draws; the fault windows of one run are "
        "not, so the interval over windows is narrower than the runs alone justify.",
        "",
        _rates_table(rates),
        "## Operating curve",
        "",
        "Every threshold scaled by one factor, from the peaks each run stored (nothing run "
        "again): a fault window counts as detected when its dwell-held statistic crosses the "
        "threshold inside it; a run and channel counts one false alarm when the statistic "
        "crosses it outside the channel's windows (grace included).",
        "",
        _curve_table(rates),
        "![operating curve](operating.png)",
        "",
    ]
    if execution.get("runs_this_session"):
        text += [
            f"This session: {execution['runs_this_session']} runs in "
            f"{execution['wall_s_this_session']:.0f} s on the {execution['executor']} executor "
            f"with {execution['workers']} workers "
            f"({execution['runs_per_minute_this_session']:.2f} runs per minute).",
            "",
        ]
    (out / "summary.md").write_text("\n".join(text))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    stored = len({r["run"] for r in rows})  # all of them, unless drawn from a stopped campaign
    title = f"{stored} random runs" + (" with model mismatch" if mismatch else "")
    distribution_plot(kept, list(RUN_METRICS), title=title).savefig(
        out / "distributions.png", dpi=100
    )
    operating_plot(rates, title=title).savefig(out / "operating.png", dpi=100)
    return summary
