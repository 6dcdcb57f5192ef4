"""report.md of the three-tank reproduction."""

from ...diagnosis import comparison_table, method_folder, method_label, runs_table


def reproduction_report(data: dict, geometry: dict, methods) -> str:
    lines = [
        "# The three-tank benchmark: reproduction",
        "",
        "Generic diagnosis of the shipped case file (`mirrorfdi diagnose --system threetank`) "
        "with the fixed features; thresholds from 6 fault-free simulated runs per diagnosis. "
        "Every method isolates by fault hypotheses (the case file's [decisions] isolation: "
        "the fewest of at most two faulty channels whose estimator explains the levels); MD "
        "(thresholds) isolates by its per-channel thresholds instead, for reference. "
        "docs/threetank.md explains the set-up.",
        "",
        f"## Isolability (order R = {geometry['order']}, every 10 s over 1800 s)",
        "",
        geometry["markdown"],
        "",
        "![angles](isolability/angles.png)",
        "",
        "## Demo: pump 1 at 60 % from 600 s, level 3 reading 2 cm high over [900, 1500] s",
        "",
        comparison_table(data["demo"], 100.0, "cm"),
        "",
        "Largest delay: over the record's fault windows. Sizes: the event's size (median "
        "effectiveness; largest sensor estimate) against the truth at its detection.",
        "",
        "![events](events.png)",
        "",
    ]
    lines += [
        f"![{method_label(m)}](demo/{method_folder(m)}/{figure}.png)\n"
        for m in methods
        for figure in ("estimates", "hypotheses")
        if figure == "estimates" or ":" not in m
    ]
    if data["held_out"] is not None:
        lines += [
            "",
            f"## {len(data['draws'])} held-out random draws",
            "",
            "One pump's loss (eta in [0.5, 0.8]) and one level sensor's bias (1 to 3 cm, 300 "
            "to 600 s) per draw, seeds not used in choosing any setting.",
            "",
            comparison_table(data["held_out"], 100.0, "cm"),
            "",
            runs_table(data["held_out"]),
            "",
        ]
    lines += ["", f"Wall time {data['wall_s']:.0f} s.", ""]
    return "\n".join(lines)
