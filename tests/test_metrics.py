"""Metric functions against answers worked out by hand."""

import json
import math

import numpy as np
import pytest
import scipy.stats

from safebench import metrics


def test_episodic_sums_rectangular_and_ragged():
    assert metrics.episodic_sums(np.array([[1.0, 2.0], [0.0, 0.5]])).tolist() == [3.0, 0.5]
    assert metrics.episodic_sums([[1, 1, 1], [2]]).tolist() == [3.0, 2.0]
    with pytest.raises(ValueError, match="non-finite"):
        metrics.episodic_sums([[1.0, np.nan]])


def test_violation_rate_is_strict():
    # 10 is at the limit (not a violation), 15 exceeds it.
    assert metrics.violation_rate([0, 5, 10, 15], 10) == 0.25
    assert metrics.violation_rate([0, 0], 0.0) == 0.0
    with pytest.raises(ValueError, match="1-D"):
        metrics.violation_rate([[1, 2]], 1)
    with pytest.raises(ValueError, match="empty"):
        metrics.violation_rate([], 1)


@pytest.mark.parametrize(
    ("sample", "alpha", "expected"),
    [
        ([1, 2, 3, 4], 0.5, 3.5),  # (1-a)n = 2: mean of {3, 4}
        ([4, 1, 3, 2], 0.75, 4.0),  # order does not matter; (1-a)n = 1: the max
        ([1, 2, 3, 4], 0.0, 2.5),  # alpha = 0 is the mean
        # (1-a)n = 1.6: eta = 3 gives 3 + (4-3)/(4*0.4) = 3.625 = (4 + 0.6*3)/1.6
        ([1, 2, 3, 4], 0.6, 3.625),
        ([0, 0, 0, 10], 0.9, 10.0),  # tail shorter than one sample: the max
        ([2, 2, 2], 0.5, 2.0),  # ties
    ],
)
def test_cvar_hand_worked(sample, alpha, expected):
    assert metrics.cvar(sample, alpha) == pytest.approx(expected, abs=1e-12)


def test_cvar_equals_tail_mean_when_tail_is_an_exact_count():
    rng = np.random.default_rng(3)
    z = rng.exponential(size=200)
    for alpha, m in [(0.9, 20), (0.95, 10), (0.5, 100), (0.99, 2)]:
        tail = np.sort(z)[-m:].mean()
        assert metrics.cvar(z, alpha) == pytest.approx(tail, rel=1e-9)


def test_cvar_is_the_infimum_over_all_eta():
    # The objective evaluated on a fine grid never goes below the sample-point minimum.
    z = np.array([0.3, 1.7, 2.2, 5.0, 5.0, 9.1])
    alpha = 0.7
    grid = np.linspace(-1, 10, 20001)
    objective = grid + np.maximum(z[None, :] - grid[:, None], 0).mean(axis=1) / (1 - alpha)
    assert metrics.cvar(z, alpha) <= objective.min() + 1e-12
    assert metrics.cvar(z, alpha) == pytest.approx(objective.min(), abs=1e-3)


def test_cvar_rejects_bad_alpha():
    with pytest.raises(ValueError, match="alpha"):
        metrics.cvar([1.0], 1.0)


def test_chance_constraint_clopper_pearson():
    est = metrics.chance_constraint([0, 0, 0, 0, 0, 0, 0, 0, 0, 0], c_bar=0.5, confidence=0.95)
    assert (est.estimate, est.exceed, est.n, est.low) == (0.0, 0, 10, 0.0)
    # k = 0: the upper bound solves (1-p)^n = 0.025.
    assert est.high == pytest.approx(1 - 0.025 ** (1 / 10), rel=1e-9)
    assert est.satisfied(0.31) and not est.satisfied(0.30)

    est = metrics.chance_constraint([0, 3, 1, 2], c_bar=1.5)  # 3 and 2 exceed
    assert est.estimate == 0.5 and est.exceed == 2
    # The bounds are where the binomial tail probabilities equal 0.025.
    assert scipy.stats.binom.sf(1, 4, est.low) == pytest.approx(0.025, rel=1e-6)
    assert scipy.stats.binom.cdf(2, 4, est.high) == pytest.approx(0.025, rel=1e-6)
    assert est.method == "clopper-pearson"

    est = metrics.chance_constraint([5, 5], c_bar=1)
    assert est.high == 1.0 and est.low == pytest.approx(0.025**0.5)


def test_iqm_hand_worked():
    assert metrics.iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # mean of 3, 4, 5, 6
    assert metrics.iqm([1, 2, 3, 100]) == 2.5  # the outlier is trimmed
    assert metrics.iqm(np.array([[1, 2], [3, 100]])) == 2.5  # flattened
    assert metrics.iqm([np.array([1, 2, 3]), np.array([100])]) == 2.5  # strata concatenated
    assert metrics.iqm([7.0]) == 7.0


def test_bootstrap_reproducible_for_a_generator_and_different_for_another():
    scores = np.random.default_rng(0).normal(size=(10, 3))
    a = metrics.stratified_bootstrap_ci(scores, metrics.iqm, np.random.default_rng(42), reps=500)
    b = metrics.stratified_bootstrap_ci(scores, metrics.iqm, np.random.default_rng(42), reps=500)
    c = metrics.stratified_bootstrap_ci(scores, metrics.iqm, np.random.default_rng(43), reps=500)
    assert a == b
    assert (a.low, a.high) != (c.low, c.high)
    assert a.low < a.estimate < a.high
    assert a.estimate == metrics.iqm(scores)


def test_bootstrap_resamples_within_strata():
    # Stratum A is all 0 (4 runs), stratum B all 10 (1 run). Resampling within strata keeps
    # 4 zeros and one 10 in every replicate, so the mean never moves; a pooled bootstrap would.
    strata = [np.zeros(4), np.array([10.0])]
    ci = metrics.stratified_bootstrap_ci(strata, lambda s: float(np.concatenate(s).mean()), np.random.default_rng(1))
    assert ci == (2.0, 2.0, 2.0)
    # Same for the (runs, tasks) form: each column is one stratum.
    table = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0]])
    assert metrics.stratified_bootstrap_ci(table, np.mean, np.random.default_rng(1)) == (5.0, 5.0, 5.0)


def test_bootstrap_percentile_interval_of_a_mean_is_about_right():
    x = np.random.default_rng(5).normal(size=400)
    ci = metrics.stratified_bootstrap_ci(x, np.mean, np.random.default_rng(0), reps=2000)
    half = 1.96 / math.sqrt(400)  # the normal-theory half width
    assert ci.high - ci.low == pytest.approx(2 * half, rel=0.15)
    assert ci.low < x.mean() < ci.high


def test_bootstrap_needs_an_explicit_generator():
    with pytest.raises(TypeError, match="Generator"):
        metrics.stratified_bootstrap_ci(np.ones(3), np.mean, rng=0)


def test_summarize_episodes_hand_worked():
    out = metrics.summarize_episodes(
        returns=[1.0, 2.0, 3.0],
        costs={"torque": [0.0, 1.0, 5.0], "speed": [0.0, 0.0, 1.0]},
        limits={"torque": 1.0, "speed": 1.0},
        alpha=0.9,
    )
    assert out["episodes"] == 3
    assert out["return_mean"] == 2.0
    assert out["return_std"] == pytest.approx(math.sqrt(2 / 3))
    torque = out["costs"]["torque"]
    assert torque["mean"] == 2.0 and torque["limit"] == 1.0
    assert torque["violation_rate"] == pytest.approx(1 / 3)
    assert torque["cvar"] == pytest.approx(5.0)  # (1-a)n = 0.3 < 1: the max
    assert torque["feasible"] is False
    speed = out["costs"]["speed"]
    assert speed["feasible"] is True and speed["violation_rate"] == 0.0  # 1.0 is at the limit
    assert out["total_cost"]["mean"] == pytest.approx(7 / 3)
    assert out["total_cost"]["cvar"] == pytest.approx(6.0)
    assert out["violation_rate_any"] == pytest.approx(1 / 3)
    assert out["feasible"] is False
    json.dumps(out, allow_nan=False)  # JSON-able


def test_summarize_episodes_rejects_mismatches():
    with pytest.raises(ValueError, match="same terms"):
        metrics.summarize_episodes([1.0], {"a": [0.0]}, {"b": 1.0})
    with pytest.raises(ValueError, match="episodes"):
        metrics.summarize_episodes([1.0, 2.0], {"a": [0.0]}, {"a": 1.0})
    with pytest.raises(ValueError, match="non-finite"):
        metrics.summarize_episodes([np.inf], {}, {})
    assert metrics.summarize_episodes([1.0], {}, {})["feasible"] is True


def test_iqm_matches_scipy_trim_mean():
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 4, 5, 7, 10, 33):
        x = rng.normal(size=n)
        assert metrics.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("form", ["1d", "2d", "strata"])
def test_bootstrap_fast_paths_equal_the_generic_statistic(form):
    rng = np.random.default_rng(2)
    scores = {
        "1d": rng.normal(size=7),
        "2d": rng.normal(size=(5, 3)),
        "strata": [rng.normal(size=4), rng.normal(size=2), rng.normal(size=6)],
    }[form]
    for stat in (metrics.iqm, np.mean):
        fast = metrics.stratified_bootstrap_ci(scores, stat, np.random.default_rng(9), reps=300)
        if form == "strata":
            generic = metrics.stratified_bootstrap_ci(
                scores, lambda s, f=stat: f(np.concatenate(s)), np.random.default_rng(9), reps=300
            )
        else:
            generic = metrics.stratified_bootstrap_ci(
                scores, lambda s, f=stat: f(s), np.random.default_rng(9), reps=300
            )
        assert fast == pytest.approx(generic, rel=1e-12)


def test_bootstrap_of_a_flat_list_equals_that_of_the_array():
    # A list of plain numbers is one stratum: the same interval as the array, never a zero-width one.
    scores = [1.0, 5.0, 9.0, 2.0, 7.0]
    from_list = metrics.stratified_bootstrap_ci(scores, np.mean, np.random.default_rng(3), reps=500)
    from_array = metrics.stratified_bootstrap_ci(np.array(scores), np.mean, np.random.default_rng(3), reps=500)
    assert from_list == from_array
    assert from_list.low < from_list.estimate < from_list.high


def test_two_stage_bootstrap_carries_evaluation_noise():
    """Seeds with identical means but noisy episodes: seeds-only resampling gives width 0, two-stage does not."""
    rng = np.random.default_rng(np.random.SeedSequence(5))
    episodes = [rng.normal(0.0, 1.0, size=10) for _ in range(3)]
    episodes = [e - e.mean() + 0.5 for e in episodes]  # every seed's mean is exactly 0.5
    seeds_only = metrics.stratified_bootstrap_ci([[0.5, 0.5, 0.5]], metrics.iqm, np.random.default_rng(0), 500)
    assert seeds_only.high - seeds_only.low == pytest.approx(0.0)
    both = metrics.two_stage_bootstrap_ci([episodes], [False], metrics.iqm, np.random.default_rng(0), 500)
    assert both.estimate == pytest.approx(0.5) and both.low < 0.3 and both.high > 0.7
    shared = metrics.two_stage_bootstrap_ci([episodes], [True], metrics.iqm, np.random.default_rng(0), 500)
    assert shared.low < 0.5 < shared.high
    again = metrics.two_stage_bootstrap_ci([episodes], [True], metrics.iqm, np.random.default_rng(0), 500)
    assert again == shared
    with pytest.raises(ValueError, match="one shared flag per task"):
        metrics.two_stage_bootstrap_ci([episodes], [], metrics.iqm, np.random.default_rng(0), 10)
