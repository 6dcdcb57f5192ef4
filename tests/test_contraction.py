"""Contraction-based gain design: the LMI holds where it was imposed, and known answers."""

import numpy as np
import pytest

from helpers import LinearSystem
from mirrorfdi import ConfigurationError
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.observers import _contraction, contraction_rates, design_observer_gain


def test_spacecraft_design_satisfies_the_lmi_at_every_sample():
    system = sc.Spacecraft()
    samples = sc.nominal_samples(sample_step=2.0)
    design = design_observer_gain(system, samples.x, samples.u_cmd, rate=2.0)
    a, c = _contraction._jacobians(system, samples.x, samples.u_cmd)
    m, gain = design.metric, design.gain
    assert np.linalg.eigvalsh(m).min() >= 1.0 - 1e-7
    for ak, ck in zip(a, c):
        closed = ak - gain @ ck
        lmi = closed.T @ m + m @ closed + 2 * 2.0 * m
        # interior-point tolerance: eigenvalues at most 1e-6 of the metric's scale above 0
        assert np.linalg.eigvalsh(lmi).max() <= 1e-6 * np.abs(m).max()
    assert design.achieved_rate >= 2.0 - 1e-6
    # between the design samples the rate barely drops (verified every 0.1 s)
    dense = sc.nominal_samples(sample_step=0.1)
    assert contraction_rates(system, m, gain, dense.x, dense.u_cmd).min() > 1.99


def test_scalar_design_has_the_closed_form_gain():
    # x' = x, y = x: contraction at rate lam needs 2 (1 - L) + 2 lam <= 0, i.e. L >= 1 + lam;
    # the smallest gain norm with M >= 1 is M = 1, L = 1 + lam.
    system = LinearSystem(np.array([[1.0]]), np.zeros((1, 1)), np.eye(1), np.zeros((1, 0)))
    for lam in (0.5, 2.0):
        d = design_observer_gain(system, np.zeros((3, 1)), np.zeros((3, 1)), rate=lam)
        assert d.gain[0, 0] == pytest.approx(1.0 + lam, rel=1e-5)
        assert d.achieved_rate == pytest.approx(lam, rel=1e-5)


def test_unseen_unstable_mode_is_reported_as_infeasible():
    system = LinearSystem(
        np.diag([1.0, -1.0]), np.zeros((2, 1)), np.array([[0.0, 1.0]]), np.zeros((1, 0))
    )
    with pytest.raises(ConfigurationError, match="outputs see every unstable mode"):
        design_observer_gain(system, np.zeros((2, 2)), np.zeros((2, 1)), rate=0.1)
    with pytest.raises(ValueError, match="rate must be >= 0"):
        design_observer_gain(system, np.zeros((2, 2)), np.zeros((2, 1)), rate=-1.0)


def test_a_kept_design_is_read_back_only_for_the_same_problem(tmp_path, monkeypatch):
    def unstable(a):
        return LinearSystem(np.array([[a]]), np.zeros((1, 1)), np.eye(1), np.zeros((1, 0)))

    xs, us = np.zeros((3, 1)), np.zeros((3, 1))
    first = design_observer_gain(unstable(1.0), xs, us, rate=0.5, cache=tmp_path)
    assert len(list(tmp_path.glob("design-*.npz"))) == 1
    solved = []
    real_solve = _contraction._solve
    monkeypatch.setattr(
        _contraction, "_solve", lambda *args: solved.append(args[5]) or real_solve(*args)
    )
    again = design_observer_gain(unstable(1.0), xs, us, rate=0.5, cache=tmp_path)
    assert solved == []  # read back, not solved
    assert again.gain.tobytes() == first.gain.tobytes()
    assert again.metric.tobytes() == first.metric.tobytes()
    assert (again.rate, again.achieved_rate, again.status) == (
        first.rate,
        first.achieved_rate,
        first.status,
    )
    # another rate, or other Jacobians at the same samples, is another problem
    other_rate = design_observer_gain(unstable(1.0), xs, us, rate=2.0, cache=tmp_path)
    other_model = design_observer_gain(unstable(3.0), xs, us, rate=0.5, cache=tmp_path)
    assert solved == [2.0, 0.5]
    assert other_rate.gain[0, 0] == pytest.approx(3.0, rel=1e-5)  # 1 + lam
    assert other_model.gain[0, 0] == pytest.approx(3.5, rel=1e-5)  # a + lam
    assert len(list(tmp_path.glob("design-*.npz"))) == 3
    # a damaged entry is solved again and rewritten
    for path in tmp_path.glob("design-*.npz"):
        path.write_bytes(b"not a design")
    repaired = design_observer_gain(unstable(1.0), xs, us, rate=0.5, cache=tmp_path)
    assert solved[-1] == 0.5 and repaired.gain[0, 0] == pytest.approx(1.5, rel=1e-5)
    assert not list(tmp_path.glob("*.tmp"))


def test_the_shipped_case_study_design_contracts_at_its_rate_along_the_nominal_loop():
    from mirrorfdi.casestudies.spacecraft import _observer
    from mirrorfdi.observers import load_design

    shipped = load_design(_observer.SHIPPED_DESIGN)
    solved = _observer.solve_observer_design()
    used = sc.observer_design()  # what the observers of the case study are built with
    assert used.gain.tobytes() == shipped.gain.tobytes()
    assert used.metric.tobytes() == shipped.metric.tobytes()
    assert shipped.rate == solved.rate == sc.OBSERVER_RATE
    # what the design is for: along the nominal loop's samples the shipped (M, L) contract
    # at the design rate (the LMI holds to Clarabel's gap of 1e-8 relative; on a model
    # whose inertia is 5 % off they contract at 4.999993 1/s, and this fails)
    samples = sc.nominal_samples(sample_step=2.0)
    rates = contraction_rates(
        sc.Spacecraft(), shipped.metric, shipped.gain, samples.x, samples.u_cmd
    )
    assert rates.min() >= sc.OBSERVER_RATE * (1 - 1e-6)
    # The gains themselves are not compared: the LMI's solutions are many, and the one an
    # interior-point solve ends at moves with rounding (on this CPU, solves for inertias of
    # 1.01 and 1.001 times the model's were 3e-5 and 3e-3 of the gain's scale from the
    # shipped file, and a solve of the model itself 2e-5). The rate is what is unique.
    assert shipped.achieved_rate == pytest.approx(solved.achieved_rate, abs=1e-6)
