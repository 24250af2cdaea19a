"""The statistics over seeds (retd3_jax.stats) on inputs whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from retd3_jax import stats

FAST = stats.Bootstrap(reps=300, seed=0)


def test_iqm_is_the_mean_of_the_middle_half():
    scores = [1, 2, 3, 4, 5, 6, 7, 1000]  # trims 2 from each end: mean(3, 4, 5, 6)
    assert stats.iqm(scores) == pytest.approx(4.5)
    assert stats.iqm([7, 1, 1000, 3, 5, 2, 6, 4]) == pytest.approx(4.5)  # order does not matter
    assert stats.iqm([1.0, 2.0, 9.0]) == pytest.approx(4.0)  # below 4 seeds nothing is trimmed: the mean
    rng = np.random.default_rng(1)
    x = rng.normal(size=10)
    assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25))


def test_interval_of_a_degenerate_distribution_is_the_value():
    est = stats.iqm_interval([3.5] * 10, FAST)
    assert (est.point, est.low, est.high) == (3.5, 3.5, 3.5)
    assert est.contains(3.5) and not est.contains(3.6)


def test_interval_covers_the_true_value_and_narrows_with_more_seeds():
    rng = np.random.default_rng(0)
    few, many = rng.normal(5.0, 1.0, 10), rng.normal(5.0, 1.0, 200)
    a, b = stats.iqm_interval(few, FAST), stats.iqm_interval(many, FAST)
    assert a.low < a.point < a.high and a.contains(5.0) and b.contains(5.0)
    assert b.high - b.low < 0.5 * (a.high - a.low)


def test_bootstrap_is_reproducible_and_leaves_numpys_global_rng_alone():
    x = np.random.default_rng(2).normal(size=12)
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = stats.iqm_interval(x, FAST)
    assert np.array_equal(np.random.get_state()[1], before)
    assert stats.iqm_interval(x, FAST) == first
    other_seed = stats.iqm_interval(x, stats.Bootstrap(reps=300, seed=1))
    assert other_seed.point == first.point and (other_seed.low, other_seed.high) != (first.low, first.high)
    # A learner's interval does not depend on the other learners of the table.
    y = x + 3.0
    together = stats.iqm_intervals({"x": x, "y": y}, FAST)
    assert together["x"] == first and together["y"] == stats.iqm_interval(y, FAST)


def test_probability_of_improvement_known_values():
    low, high = np.arange(10.0), np.arange(10.0) + 100.0
    dominated = stats.probability_of_improvement(high, low, FAST)
    assert (dominated.point, dominated.low, dominated.high) == (1.0, 1.0, 1.0)
    assert stats.probability_of_improvement(low, high, FAST).point == 0.0
    same = stats.probability_of_improvement(low, low.copy(), FAST)
    assert same.point == 0.5 and same.contains(0.5)
    # Lower is better: the dominated pair swaps.
    assert stats.probability_of_improvement(low, high, FAST, higher_is_better=False).point == 1.0
    # Ties count half: x = [1, 2], y = [2, 3]: pairs (1,2) 0, (1,3) 0, (2,2) 0.5, (2,3) 0 -> 0.125.
    assert stats.probability_of_improvement([1, 2], [2, 3], FAST).point == pytest.approx(0.125)
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=7), rng.normal(size=9)
    assert (stats.probability_of_improvement(a, b, FAST).point + stats.probability_of_improvement(b, a, FAST).point
            == pytest.approx(1.0))


def test_improvement_over_a_reference():
    per = {"ref": [1.0, 2.0, 3.0], "better": [10.0, 11.0, 12.0], "worse": [-3.0, -2.0, -1.0]}
    out = stats.improvement_over(per, "ref", FAST)
    assert set(out) == {"better", "worse"}
    assert out["better"].point == 1.0 and out["worse"].point == 0.0
    with pytest.raises(KeyError, match="reference learner 'nope'"):
        stats.improvement_over(per, "nope", FAST)


def test_verdicts_say_who_is_better_only_when_the_interval_excludes_half():
    low, high = list(range(10)), [x + 100.0 for x in range(10)]
    v = stats.verdict("A", high, "B", low, FAST)
    assert v.separated and v.better == "A"
    assert v.text == "A > B: P(A > B) = 1.00 [1.00, 1.00] (95 % CI, 10 vs 10 seeds)"
    mirror = stats.verdict("A", low[:8], "B", high, FAST)
    assert mirror.better == "B" and mirror.estimate.point == 0.0
    assert mirror.text == "B > A: P(B > A) = 1.00 [1.00, 1.00] (95 % CI, 10 vs 8 seeds)"
    close = stats.verdict("A", low, "B", [x + 0.5 for x in low], FAST)
    assert not close.separated and close.better is None and close.estimate.contains(0.5)
    assert close.text.startswith("A and B not separated: P(A > B) = 0.45 [")
    assert close.text.endswith("(95 % CI, 10 vs 10 seeds); the interval contains 0.5")
    fewer_steps = stats.verdict("A", [1e5] * 4, "B", [stats.NEVER] * 4, FAST, higher_is_better=False)
    assert fewer_steps.better == "A"


def test_never_reaching_a_threshold():
    steps, rates = [100, 200, 300, 400], [0.5, 0.95, 0.8, 1.0]
    assert stats.first_reaching(steps, rates, 0.9) == 200
    assert stats.first_reaching(steps[::-1], rates[::-1], 0.9) == 200  # any order
    assert stats.first_reaching(steps, [0.1, math.nan, 0.5, 0.89], 0.9) == stats.NEVER
    assert stats.first_reaching([], [], 0.9) == stats.NEVER
    with pytest.raises(ValueError, match="one length"):
        stats.first_reaching([1, 2], [0.5], 0.9)
    # The IQM needs finite scores: NEVER is refused until censored at the budget.
    times = [1e5, 2e5, 3e5, 4e5, 5e5, 6e5, stats.NEVER, stats.NEVER]
    with pytest.raises(ValueError, match="late: infinite score"):
        stats.iqm_interval(times, FAST, name="late")
    assert stats.censor(times, 1e6)[1] == 2
    # Two of 8 censored are trimmed: the IQM does not depend on the budget, and equals the
    # middle half of the walked times (3e5, 4e5, 5e5, 6e5).
    a, b = stats.iqm_interval(times, FAST, censor_at=1e6), stats.iqm_interval(times, FAST, censor_at=5e6)
    assert a.point == b.point == pytest.approx(4.5e5) and a.censored == 2
    # Three of 8 are not: then it does, and the table marks it a lower bound.
    three = times[:5] + [stats.NEVER] * 3
    assert stats.iqm_interval(three, FAST, censor_at=1e6).point < stats.iqm_interval(three, FAST, censor_at=2e6).point
    with pytest.raises(ValueError, match="must be finite"):
        stats.censor(times, math.inf)
    # Rank statistics take NEVER as worse than any time; two nevers tie.
    p = stats.probability_of_improvement([1e5, 2e5, stats.NEVER], [stats.NEVER] * 3, FAST, higher_is_better=False)
    assert p.point == pytest.approx((3 + 3 + 1.5) / 9)


def test_performance_profile_fractions_and_degenerate_bands():
    prof = stats.performance_profiles({"a": [1.0, 2.0, 3.0, 4.0], "c": [2.0] * 5}, [0.0, 2.5, 4.0], FAST)
    np.testing.assert_allclose(prof["a"].fraction, [1.0, 0.5, 0.0])
    np.testing.assert_allclose(prof["c"].fraction, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(prof["c"].low, prof["c"].fraction)
    np.testing.assert_allclose(prof["c"].high, prof["c"].fraction)
    assert np.all(prof["a"].low <= prof["a"].fraction) and np.all(prof["a"].fraction <= prof["a"].high)
    assert prof["a"].low[1] < 0.5 < prof["a"].high[1]


@pytest.mark.parametrize("scores, message", [
    ([], "seeds of X: expected a non-empty 1-D"),
    ([[1.0, 2.0]], "seeds of X: expected a non-empty 1-D"),
    ([1.0, math.nan], "seeds of X: NaN score at seed index 1"),
])
def test_bad_scores_are_refused_naming_the_learner(scores, message):
    with pytest.raises(ValueError, match=message):
        stats.iqm_interval(scores, FAST, name="seeds of X")


@pytest.mark.parametrize("kwargs, message", [
    ({"reps": 0}, "reps must be a positive integer"),
    ({"reps": 2.5}, "reps must be a positive integer"),
    ({"confidence": 1.0}, "confidence must be in"),
    ({"seed": -1}, "seed must be an integer in"),
])
def test_bad_bootstrap_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        stats.Bootstrap(**kwargs)


def test_the_interval_figure_keeps_its_title_and_tick_labels_apart():
    import matplotlib.pyplot as plt

    from retd3_jax import figures

    # the scales of the default command's 10-seed runs: returns ~1000-1300, rates 0-1, steps ~2e6-5e6
    per_metric = {"final_return": [(1066, 988, 1111), (1104, 1042, 1149), (1290, 1287, 1293)],
                  "walking_rate": [(0.0, 0.0, 0.02), (0.09, 0.01, 0.32), (1.0, 1.0, 1.0)],
                  "steps_to_walk": [(5.25e6, 5.2e6, 5.25e6)] * 2 + [(2.05e6, 1.88e6, 2.29e6)]}
    learners = {label: {"iqm": {k: stats.Estimate(*v[i]) for k, v in per_metric.items()}}
                for i, label in enumerate(["RE-TD3", "TD3", "PPO"])}
    fig = figures.interval_figure({"learners": learners, "bootstrap": {"confidence": 0.95}})
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = fig.axes
    assert [ax.get_title() for ax in axes] == [m.title for m in figures.SEED_METRICS if m.key in per_metric]
    (suptitle,) = [t.get_window_extent(renderer) for t in fig.texts if t.get_text().startswith("IQM and 95 %")]
    assert all(suptitle.y0 >= ax.title.get_window_extent(renderer).y1 for ax in axes)
    for left, right in zip(axes, axes[1:]):  # each panel with its drawn tick labels clear of the next
        assert left.get_tightbbox(renderer).x1 < right.get_tightbbox(renderer).x0
    plt.close(fig)
