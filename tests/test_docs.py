"""The README's example and the own-system walk-through run as printed."""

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


def test_the_own_system_walk_through_runs_as_printed(tmp_path, monkeypatch):
    import json

    from typer.testing import CliRunner

    from helpers import cli_said
    from mirrorfdi.cli._app import app

    page = (README.parent / "docs" / "own-system.md").read_text()
    for fence, name in (("python", "tanks.py"), ("toml", "tanks.toml")):
        code = re.search(rf"```{fence}\n(# {re.escape(name)}\n.*?)```", page, flags=re.S)
        assert code, f"docs/own-system.md prints {name}"
        (tmp_path / name).write_text(code.group(1))
    command = re.search(r"mirrorfdi (isolability --case tanks.toml --out \S+)", page).group(1)
    args = command.replace("--out out/", f"--out {tmp_path}/out/").split()
    args[2] = str(tmp_path / "tanks.toml")
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, cli_said(result)
    data = json.loads((tmp_path / "out" / "tanks" / "isolability.json").read_text())
    # as the page says: every channel isolable at every operating point
    assert all(c["frac_isolable"] == 1.0 for c in data["channels"].values())
    assert data["n_samples"] == 121

    # 4-5: the file, then its diagnosis, with the figures the page prints
    script = re.search(r"```python\n(# make_file.py.*?)```", page, flags=re.S)
    assert script, "docs/own-system.md prints make_file.py"
    monkeypatch.chdir(tmp_path)
    exec(compile(script.group(1), "make_file.py", "exec"), {"__name__": "make_file"})
    command = re.search(r"mirrorfdi (diagnose faulty.csv --case tanks.toml --out \S+)", page)
    result = CliRunner().invoke(app, command.group(1).split())
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((tmp_path / "out" / "diagnosis" / "diagnosis.json").read_text())
    assert said["isolated"] == ["Q", "level 1"]
    q, level = said["events"]
    # as printed: rounded to the page's digits
    assert (round(q["detected_at"]), round(q["size"], 3)) == (538, 0.607)
    assert (round(level["detected_at"]), round(1e3 * level["size"], 1)) == (548, -7.9)
    assert said["thresholds"]["level 1"] == 0.005

    # 6: isolation by hypotheses on the same file, with the figures the page prints
    command = re.search(r"mirrorfdi (diagnose faulty.csv .* --isolation hypotheses)", page)
    result = CliRunner().invoke(app, command.group(1).split())
    assert result.exit_code == 0, cli_said(result)
    said = json.loads((tmp_path / "out" / "hypotheses" / "diagnosis.json").read_text())
    events = {e["channel"]: e for e in said["events"]}
    assert len(events) == len(said["events"]) == 3
    q, one, two = events["Q"], events["level 1"], events["level 2"]
    assert (round(q["detected_at"]), q["cleared_at"], round(q["size"], 3)) == (587, None, 0.6)
    assert (round(one["detected_at"]), round(one["cleared_at"])) == (511, 606)
    assert (round(two["detected_at"]), round(two["cleared_at"])) == (548, 606)
