"""Case files: a model written here, in a test, and never imported by the package, goes
through `mirrorfdi isolability --case` to the angles SciPy gives on its hand-written output
map; every kind of wrong case file is refused naming its key; the shipped three-tank case
equals the case study's own set-up."""

import textwrap

import numpy as np
import pytest
import scipy.linalg
from typer.testing import CliRunner

from helpers import TWO_TANKS_MODULE as OWN_MODEL
from helpers import cli_said
from mirrorfdi.cli._app import app
from mirrorfdi.diagnosis import CaseError, load_case

runner = CliRunner()

CASE = """
[model]
class = "own_tanks:TwoTanks"
path = "."
parameters = {{ a = 0.5, b = 2.0, c = 0.25 }}

[controller]
class = "own_tanks:Hold"
path = "."
parameters = {{ gain = 1.0 }}
initial_state = [1.0, 2.0]

[simulation]
dt_s = 0.01
horizon_s = {horizon}
sample_step_s = 1.0
"""


def _case(tmp_path, text=None, horizon=20.0):
    (tmp_path / "own_tanks.py").write_text(OWN_MODEL)
    path = tmp_path / "case.toml"
    path.write_text(CASE.format(horizon=horizon) if text is None else text)
    return path


def _scipy_angles(variant):
    a, b, c = 0.5, 2.0, 0.25
    c_r = np.vstack([np.eye(2), [[-a, 0.0], [a, -c]]])  # d(y, y')/dx
    sig = np.column_stack([[0.0, 0.0, b, 0.0], [1.0, 0, 0, 0], [0.0, 1, 0, 0]])  # fa, fs1, fs2
    out = []
    for i in range(3):
        residue = np.delete(sig, i, axis=1)
        if variant == "decoupled":
            residue = np.hstack([residue, c_r])
        out.append(np.degrees(scipy.linalg.subspace_angles(sig[:, [i]], residue).min()))
    return out


@pytest.mark.parametrize("variant", ["paper", "decoupled"])
def test_a_model_of_its_own_goes_through_isolability_case(tmp_path, variant):
    import json

    path = _case(tmp_path)
    out = tmp_path / variant
    args = ["isolability", "--case", str(path), "--order", "1", "--variant", variant]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, cli_said(result)
    data = json.loads((out / "isolability.json").read_text())
    assert data["n_samples"] == 21 and data["system"] == "case"
    assert [c["label"] for c in data["channels"].values()] == ["pump", "sensor 1", "sensor 2"]
    # a linear model: the same map at every sample
    for (name, got), ref in zip(data["channels"].items(), _scipy_angles(variant)):
        assert got["min_deg"] == pytest.approx(ref, abs=1e-6), name
        assert got["max_deg"] == pytest.approx(ref, abs=1e-6), name


WRONG = [
    ("[model]\nclass = 'own_tanks:TwoTanks'\n", "has no [controller] table"),
    ("", "has no [model] table"),
    ("[model]\nclas = 'x:Y'\n[controller]\n[simulation]\n", "[model] has unknown keys ['clas']"),
    ("[model]\n[controller]\n[simulation]\n", "[model] has no 'class'"),
    ("[model]\nclass = 'no_such_module:X'\n[controller]\n[simulation]\n",
     "[model] class 'no_such_module:X': cannot import 'no_such_module'"),
    ("[model]\nclass = 'own_tanks:Nope'\npath = '.'\n[controller]\n[simulation]\n",
     "[model] class 'own_tanks:Nope': own_tanks has no 'Nope'"),
    ("[model]\nclass = 'own_tanks:Hold'\npath = '.'\n[controller]\n[simulation]\n",
     "Hold(...) refused them"),
    ("[model]\nclass = 'own_tanks:TwoTanks'\npath = '.'\nparameters = { d = 1 }\n"
     "[controller]\n[simulation]\n", "[model] parameters: TwoTanks(...) refused them"),
    ("[model]\nclass = 'own_tanks:TwoTanks'\npath = '.'\n[controller]\nclass = 'own_tanks:TwoTanks'"
     "\npath = '.'\n[simulation]\n", "[controller] class TwoTanks is not an AbstractController"),
    ("[model]\nclass = 'fractions:Fraction'\n[controller]\n[simulation]\n",
     "[model] class Fraction is not an AbstractControlAffineSystem"),
    ("[model]\nclass = 'own_tanks:TwoTanks'\npath = '.'\n[controller]\nclass = 'own_tanks:Hold'\n"
     "path = '.'\ninitial_state = [1.0, 2.0, 3.0]\n[simulation]\n",
     "[controller] initial_state has 3 values; the model has 2 states"),
    ("[model]\nclass = 'own_tanks:TwoTanks'\npath = '.'\n[controller]\nclass = 'own_tanks:Hold'\n"
     "path = '.'\ninitial_state = [1.0, 2.0]\n[simulation]\ndt_s = 0.01\nhorizon_s = 0.015\n",
     "[simulation] horizon_s = 0.015 s is not a whole number of steps dt_s = 0.01 s"),
    ("[model]\nclass = 'own_tanks:TwoTanks'\npath = '.'\n[controller]\nclass = 'own_tanks:Hold'\n"
     "path = '.'\ninitial_state = [1.0, 2.0]\n[simulation]\ndt_s = 0.01\nhorizon_s = 1.0\n"
     "[telemetry]\noutputs = { level_3 = 'L3' }\n",
     "[telemetry] outputs names ['level_3'], not outputs of the model (level_1, level_2)"),
    ("[model]\nclass = 'own_tanks:TwoTanks'\npath = '.'\n[controller]\nclass = 'own_tanks:Hold'\n"
     "path = '.'\ninitial_state = [1.0, 2.0]\n[simulation]\ndt_s = 0.01\nhorizon_s = 1.0\n"
     "[noise]\noutputs = [1e-3]\n", "[noise] outputs has 1 values; the model has 2 outputs"),
    ("[model\n", "is not valid TOML"),
    ("[modle]\n", "unknown tables ['modle']"),
]  # fmt: skip


@pytest.mark.parametrize("text, said", WRONG)
def test_a_wrong_case_file_is_refused_naming_its_key(tmp_path, text, said):
    path = _case(tmp_path, textwrap.dedent(text))
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert said in str(info.value) and str(path) in str(info.value)


def test_a_wrong_case_file_on_the_command_line_is_one_clear_line(tmp_path):
    path = _case(tmp_path, "[modle]\n")
    result = runner.invoke(app, ["isolability", "--case", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code != 0 and "unknown tables ['modle']" in cli_said(result)


def test_the_shipped_three_tank_case_is_the_case_studys_own_set_up():
    from mirrorfdi.casestudies import threetank as tt

    case = load_case(tt.CASE_FILE)
    np.testing.assert_allclose(case.initial_state, tt.initial_state(), rtol=0, atol=1e-15)
    assert (case.dt, case.horizon) == (tt.DT, tt.HORIZON)
    assert case.output_columns == ("h1", "h2", "h3") and case.input_columns == ("Q1", "Q2")
    np.testing.assert_array_equal(case.noise_std, np.full(3, tt.NOISE_STD))
