"""Isolation by fault hypotheses (`mirrorfdi.diagnosis._hypotheses`): the hypotheses, the
windowed fit statistic against a loop written here, and the minimal diagnoses against a
set-by-set reference on random fits."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mirrorfdi.diagnosis._hypotheses import fault_hypotheses, fit_statistic, minimal_diagnoses


@pytest.mark.parametrize("c, k", [(5, 2), (7, 3), (3, 5), (1, 1)])
def test_the_hypotheses_are_every_set_of_at_most_k_channels_once(c, k):
    hyps = fault_hypotheses(c, k)
    assert hyps[0] == ()
    assert len(hyps) == sum(math.comb(c, j) for j in range(min(c, k) + 1))
    assert len({frozenset(h) for h in hyps}) == len(hyps)
    assert all(len(h) <= k and all(0 <= i < c for i in h) for h in hyps)
    assert [len(h) for h in hyps] == sorted(len(h) for h in hyps)


@pytest.mark.parametrize("k", [0, -1, 1.5, True])
def test_a_hypothesis_size_that_is_not_a_count_is_refused(k):
    with pytest.raises(ValueError, match="max_faults"):
        fault_hypotheses(4, k)


def test_too_many_hypotheses_are_refused_naming_the_setting():
    assert len(fault_hypotheses(22, 1)) == 23
    with pytest.raises(ValueError, match=r"make 299 hypotheses.*lower \[decisions\] max_faults"):
        fault_hypotheses(12, 3)  # 1 + 12 + 66 + 220 = 299


def _fit_by_loop(t, r, sigma, window):
    """The trailing-window mean of sum_i (r_i / sigma_i)^2, sample by sample."""
    step = t[1] - t[0]
    n = max(1, round(window / step))
    out = np.empty(r.shape[:2])
    for h in range(r.shape[0]):
        for k in range(r.shape[1]):
            lo = max(0, k + 1 - n)
            out[h, k] = np.mean(np.sum((r[h, lo : k + 1] / sigma) ** 2, axis=1))
    return out


@pytest.mark.parametrize("window", [0.05, 0.3, 1.0, 50.0])
def test_the_fit_statistic_is_the_trailing_mean_of_the_whitened_residual(window):
    rng = np.random.default_rng(3)
    t = 0.1 * np.arange(40)
    r = rng.normal(size=(3, 40, 2)) * [1e-3, 5e-3]
    sigma = np.array([1e-3, 5e-3])
    np.testing.assert_allclose(
        fit_statistic(t, r, sigma, window), _fit_by_loop(t, r, sigma, window), rtol=1e-12
    )


def test_on_white_noise_the_fit_statistic_is_the_number_of_outputs():
    # E sum_i (v_i / sigma_i)^2 = p; over 1e4 samples of a 2e4-sample run, within 3 % (the
    # mean of 3e4 chi-square(1) terms has a relative std of sqrt(2 / 3e4) = 0.8 %)
    rng = np.random.default_rng(0)
    t = np.arange(20000) * 0.01
    sigma = np.array([2.0, 0.5, 1e-3])
    r = rng.normal(size=(1, 20000, 3)) * sigma
    assert fit_statistic(t, r, sigma, 100.0)[0, -1] == pytest.approx(3.0, rel=0.03)


def _reference(fit_column, hyps, c, tau):
    """Reiter's rule, set by set: the fitting hypotheses of the fewest channels, and what
    every one of them holds."""
    fitting = [set(h) for h, j in zip(hyps, fit_column) if j <= tau]
    if not fitting:
        return set(), -1
    fewest = min(len(h) for h in fitting)
    minimal = [h for h in fitting if len(h) == fewest]
    common = set.intersection(*minimal) if fewest else set()
    scores = [(j, i) for i, (h, j) in enumerate(zip(hyps, fit_column)) if j <= tau]
    best = min((j, i) for j, i in scores if len(hyps[i]) == fewest)[1]
    return common, best


@settings(max_examples=60, deadline=None)
@given(
    arrays(float, (16, 6), elements=st.floats(0.5, 10.0)),
    st.floats(2.0, 8.0),
)
def test_the_minimal_diagnoses_match_a_set_by_set_reference(fit, tau):
    hyps = fault_hypotheses(5, 2)
    isolated, best = minimal_diagnoses(fit, hyps, 5, tau)
    for k in range(fit.shape[1]):
        common, ref_best = _reference(fit[:, k], hyps, 5, tau)
        assert set(np.flatnonzero(isolated[k])) == common
        assert best[k] == ref_best


def test_two_equally_small_explanations_isolate_only_what_they_share():
    hyps = fault_hypotheses(4, 2)
    fit = np.full((len(hyps), 4), 100.0)
    fit[0, 0] = 1.0  # sample 0: no fault
    fit[hyps.index((1,)), 1] = fit[hyps.index((2,)), 1] = 1.0  # sample 1: 1 or 2
    fit[hyps.index((0, 3)), 2] = fit[hyps.index((1, 3)), 2] = 1.0  # sample 2: 3 and 0 or 1
    fit[hyps.index((2,)), 3] = 2.0  # sample 3: 2 fits, and so do larger sets
    fit[hyps.index((2, 3)), 3] = 0.5
    isolated, best = minimal_diagnoses(fit, hyps, 4, 3.0)
    assert [set(np.flatnonzero(row)) for row in isolated] == [set(), set(), {3}, {2}]
    assert best[0] == 0 and best[3] == hyps.index((2,))
    nothing, none = minimal_diagnoses(fit, hyps, 4, 0.1)
    assert not nothing.any() and (none == -1).all()


def test_a_hypothesis_that_leaves_a_small_share_of_the_no_fault_residual_fits():
    hyps = fault_hypotheses(2, 1)
    fit = np.array([[1e5, 1e5], [50.0, 200.0], [900.0, 900.0]])  # none, {0}, {1}
    isolated, best = minimal_diagnoses(fit, hyps, 2, 4.0, share=1e-3)
    assert isolated.tolist() == [[True, False], [False, False]]
    assert best.tolist() == [1, -1]


def test_a_confirmed_isolation_holds_over_a_stretch_that_nothing_explains():
    hyps = fault_hypotheses(2, 1)
    # samples 0-3: {0} fits; 4-5: nothing fits; 6: {1} fits; 7: nothing fits
    fit = np.full((3, 8), 50.0)
    fit[1, :4] = fit[2, 6] = 1.0
    held, best = minimal_diagnoses(fit, hyps, 2, 4.0, confirmed=3)
    assert held[:, 0].tolist() == [True] * 6 + [False, False]
    assert held[:, 1].tolist() == [False] * 6 + [True, False]  # one sample is not confirmed
    assert best.tolist() == [1, 1, 1, 1, -1, -1, 2, -1]
    fresh, _ = minimal_diagnoses(fit, hyps, 2, 4.0, confirmed=5)
    assert not fresh[4:6].any()  # four samples do not confirm at five
