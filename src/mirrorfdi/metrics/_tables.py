"""Markdown tables of metrics, so that reports print exactly the numbers in the JSON."""

import math


def fmt(value, digits: int = 3) -> str:
    """A number to ``digits`` significant figures; ``None``/NaN as an en dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def markdown_table(header: list[str], rows: list[list], digits: int = 3) -> str:
    """A GitHub-flavoured Markdown table; cells through `fmt`, with ``|`` escaped."""
    if any(len(r) != len(header) for r in rows):
        raise ValueError(f"every row needs {len(header)} cells.")

    def cell(c):
        return fmt(c, digits).replace("|", "\\|")

    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"
