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
