"""The README's example runs as printed."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has a Python example"
    for code in blocks:
        exec(compile(code, str(README), "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out
    assert "0.4" in printed and "0.02" in printed  # eta inside the window, the bias


def test_readme_metrics_table_is_the_one_make_demo_wrote():
    report = (README.parent / "docs" / "demo" / "report.md").read_text()
    table = report.split("## Metrics\n\n", 1)[1].split("\n\n", 1)[0]
    assert table.count("\n") > 4 and table in README.read_text()
    for figure in re.findall(r"\]\((docs/demo/[^)]+\.png)\)", README.read_text()):
        assert (README.parent / figure).is_file(), figure
