"""Statistics over seeds for the experiment tables: thin wrappers around rliable.

Our data: one learner (an algorithm, or RE-TD3 at one N) is a 1-D sequence of per-seed scores,
one number per seed: its final evaluation return, its walking rate, its env steps to walk.
rliable (Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical
Precipice") works on (runs, tasks) matrices; we have one task, so a learner is a (seeds, 1) column.
What it computes, and so what these functions return:

* IQM, the interquartile mean: the mean of the middle 50 % of the seeds' scores (scipy's
  `trim_mean(0.25)`, which trims floor(n / 4) seeds from each end: below 4 seeds it is the mean).
* Intervals: stratified bootstrap percentile intervals (seeds resampled with replacement),
  95 % unless `Bootstrap.confidence` says otherwise.
* P(X > Y), the probability of improvement: the chance that a random seed of X scores better than
  a random seed of Y, ties counting half (Mann-Whitney U / (n_x n_y)); its interval resamples each
  learner's seeds independently. P(X > Y) + P(Y > X) = 1.
* Performance profiles: the fraction of seeds scoring above tau, for every tau, with bootstrap bands.

Reproducible tables: rliable's bootstrap draws its indices from NumPy's global legacy RNG
(`np.random.choice`), not from the `random_state` it accepts. Every function here seeds that RNG
with `Bootstrap.seed` and restores its previous state afterwards, so an interval depends only on
the scores it is about and the bootstrap settings, not on which other learners share the table or
on the order of the calls.

Never reaching a threshold: a time-to-threshold score (env steps to walk) is `NEVER` (+inf) for a
seed that never got there. Rank statistics (P(X > Y), profiles) take +inf as it is: never is worse
than any time, and two seeds that never walked tie. The IQM and its interval need finite numbers
(a bootstrap percentile between a number and inf is NaN), so `censor` first replaces NEVER by the
run's budget (its env steps): as the budget is at least every observed time, the IQM is exact while
at most floor(n / 4) seeds are censored (they are trimmed) and a lower bound otherwise;
`Estimate.censored` records how many were.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from typing import Iterator, Mapping, Sequence

import numpy as np

NEVER = math.inf  # the time-to-threshold score of a seed that never reached the threshold


@dataclasses.dataclass(frozen=True)
class Bootstrap:
    """Settings of every bootstrap interval: replications, the RNG seed, the coverage."""

    reps: int = 2000
    seed: int = 0
    confidence: float = 0.95

    def __post_init__(self):
        if int(self.reps) != self.reps or self.reps < 1:
            raise ValueError(f"bootstrap reps must be a positive integer, got {self.reps!r}")
        if int(self.seed) != self.seed or not 0 <= self.seed < 2 ** 32:  # NumPy's legacy seeds
            raise ValueError(f"bootstrap seed must be an integer in [0, 2^32), got {self.seed!r}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"bootstrap confidence must be in (0, 1), got {self.confidence!r}")

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A point estimate and its bootstrap interval [low, high]; `censored`: seeds censored first."""

    point: float
    low: float
    high: float
    censored: int = 0

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high

    def as_dict(self) -> dict[str, float]:
        out = {"point": self.point, "low": self.low, "high": self.high}
        if self.censored:
            out["censored"] = self.censored
        return out

    def text(self, fmt: str = ".2f") -> str:
        return f"{format(self.point, fmt)} [{format(self.low, fmt)}, {format(self.high, fmt)}]"


@dataclasses.dataclass(frozen=True)
class Profile:
    """A performance profile: at each tau, the fraction of seeds scoring above it, with its band."""

    taus: np.ndarray
    fraction: np.ndarray
    low: np.ndarray
    high: np.ndarray


@dataclasses.dataclass(frozen=True)
class Verdict:
    """Whether learner `a` or `b` is better, as far as P(a > b)'s interval can tell."""

    a: str
    b: str
    estimate: Estimate  # P(a > b)
    better: str | None  # a, b, or None when the interval contains 0.5
    text: str

    @property
    def separated(self) -> bool:
        return self.better is not None


def scores_column(scores: Sequence[float] | np.ndarray, name: str = "scores", finite: bool = False) -> np.ndarray:
    """`scores` (one per seed) as rliable's (seeds, 1) matrix; ValueError naming `name` on an empty
    or not 1-D sequence, on NaN, and (with `finite`) on an infinite score."""
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D sequence of per-seed scores, got shape {x.shape}")
    if np.isnan(x).any():
        raise ValueError(f"{name}: NaN score at seed index {int(np.flatnonzero(np.isnan(x))[0])}")
    if finite and not np.isfinite(x).all():
        raise ValueError(f"{name}: infinite score (a seed that never reached a threshold?); censor it first "
                         "(retd3_jax.stats.censor)")
    return x[:, None]


def _rliable():
    """rliable's `library` and `metrics`, imported on first use: they import arch, statsmodels and
    pandas, seconds that the flag parsing of the experiment runner need not spend."""
    from rliable import library, metrics

    return library, metrics


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """NumPy's global legacy RNG, which rliable's bootstrap draws from, seeded for the block."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


def _interval(data: np.ndarray | list[np.ndarray], func, bootstrap: Bootstrap) -> tuple[float, float, float]:
    rly, _ = _rliable()
    with _seeded(bootstrap.seed):
        point, interval = rly.get_interval_estimates({"": data}, func, reps=int(bootstrap.reps),
                                                     confidence_interval_size=bootstrap.confidence)
    return float(point[""][0]), float(interval[""][0, 0]), float(interval[""][1, 0])


def _iqm(scores: np.ndarray) -> np.ndarray:
    return np.array([_rliable()[1].aggregate_iqm(scores)])


def iqm(scores: Sequence[float], name: str = "scores") -> float:
    """The interquartile mean of per-seed scores."""
    return float(_iqm(scores_column(scores, name))[0])


def censor(scores: Sequence[float], at: float) -> tuple[np.ndarray, int]:
    """(scores with every NEVER replaced by `at`, how many were): for the IQM of a time metric,
    `at` the budget. `at` must be finite."""
    if not math.isfinite(at):
        raise ValueError(f"censor: the censoring value must be finite, got {at!r}")
    x = np.asarray(scores, dtype=np.float64)
    never = np.isposinf(x)
    return np.where(never, float(at), x), int(never.sum())


def iqm_interval(scores: Sequence[float], bootstrap: Bootstrap = Bootstrap(), name: str = "scores",
                 censor_at: float | None = None) -> Estimate:
    """IQM of per-seed scores with its stratified bootstrap interval. With `censor_at`, NEVER
    scores count as that value first (see the module docstring)."""
    censored = 0
    if censor_at is not None:
        scores, censored = censor(scores, censor_at)
    point, low, high = _interval(scores_column(scores, name, finite=True), _iqm, bootstrap)
    return Estimate(point, low, high, censored)


def iqm_intervals(per_learner: Mapping[str, Sequence[float]], bootstrap: Bootstrap = Bootstrap()) -> dict[str, Estimate]:
    """`iqm_interval` of each learner, each with the same bootstrap seed."""
    return {name: iqm_interval(s, bootstrap, name) for name, s in per_learner.items()}


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.array([_rliable()[1].probability_of_improvement(x, y)])


def probability_of_improvement(x: Sequence[float], y: Sequence[float], bootstrap: Bootstrap = Bootstrap(),
                               higher_is_better: bool = True, names: tuple[str, str] = ("x", "y")) -> Estimate:
    """P(X > Y), "better" meaning higher scores (or, with `higher_is_better=False`, lower ones),
    with its bootstrap interval. NEVER scores are allowed: the statistic uses ranks only."""
    cx, cy = scores_column(x, names[0]), scores_column(y, names[1])
    if not higher_is_better:
        cx, cy = -cx, -cy
    return Estimate(*_interval([cx, cy], _improvement, bootstrap))


def improvement_over(per_learner: Mapping[str, Sequence[float]], reference: str, bootstrap: Bootstrap = Bootstrap(),
                     higher_is_better: bool = True) -> dict[str, Estimate]:
    """P(learner > reference) for every other learner."""
    if reference not in per_learner:
        raise KeyError(f"reference learner {reference!r} not among {sorted(per_learner)}")
    return {name: probability_of_improvement(s, per_learner[reference], bootstrap, higher_is_better, (name, reference))
            for name, s in per_learner.items() if name != reference}


def _p(value: float, neighbour_of_half: bool) -> str:
    """A probability to 2 decimals, or 3 where 2 would print an interval bound as 0.50 that is not 0.5."""
    text = f"{value:.2f}"
    return f"{value:.3f}" if neighbour_of_half and text == "0.50" and value != 0.5 else text


def verdict(a: str, a_scores: Sequence[float], b: str, b_scores: Sequence[float],
            bootstrap: Bootstrap = Bootstrap(), higher_is_better: bool = True) -> Verdict:
    """A sentence-ready verdict on two learners from P(a > b) and its interval:
    "A > B: P(A > B) = 0.82 [0.64, 0.95] (10 vs 10 seeds)" when the interval lies above 0.5 (and
    the mirror image, P(B > A), when below), "A and B not separated: ..." when it contains 0.5.
    ">" reads "better than": for a metric where lower is better (env steps to walk), lower."""
    est = probability_of_improvement(a_scores, b_scores, bootstrap, higher_is_better, (a, b))
    level = f"{100 * bootstrap.confidence:g} % CI"

    def p_text(first, n_first, second, n_second, e):
        return (f"P({first} > {second}) = {_p(e.point, False)} [{_p(e.low, True)}, {_p(e.high, True)}] "
                f"({level}, {n_first} vs {n_second} seeds)")

    na, nb = len(a_scores), len(b_scores)
    if est.low > 0.5:
        return Verdict(a, b, est, a, f"{a} > {b}: {p_text(a, na, b, nb, est)}")
    if est.high < 0.5:
        # P(b > a) = 1 - P(a > b) in every bootstrap sample, so its interval is the mirror image.
        mirror = Estimate(1.0 - est.point, 1.0 - est.high, 1.0 - est.low)
        return Verdict(a, b, est, b, f"{b} > {a}: {p_text(b, nb, a, na, mirror)}")
    return Verdict(a, b, est, None, f"{a} and {b} not separated: {p_text(a, na, b, nb, est)}; the interval contains 0.5")


def performance_profiles(per_learner: Mapping[str, Sequence[float]], taus: Sequence[float],
                         bootstrap: Bootstrap = Bootstrap()) -> dict[str, Profile]:
    """Each learner's performance profile (fraction of seeds scoring above each tau) and its band."""
    rly, _ = _rliable()
    taus = np.asarray(taus, dtype=np.float64)
    out = {}
    for name, s in per_learner.items():
        column = scores_column(s, name)
        with _seeded(bootstrap.seed):
            profile, band = rly.create_performance_profile({name: column}, taus, reps=int(bootstrap.reps),
                                                           confidence_interval_size=bootstrap.confidence)
        out[name] = Profile(taus, np.asarray(profile[name], float), np.asarray(band[name][0], float),
                            np.asarray(band[name][1], float))
    return out


def first_reaching(steps: Sequence[float], values: Sequence[float], threshold: float) -> float:
    """The smallest of `steps` whose value is at least `threshold` (env steps to walk from a seed's
    (env steps, walking rate) evaluations, in any order); NEVER if none is. NaN values never count."""
    steps, values = np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64)
    if steps.shape != values.shape or steps.ndim != 1:
        raise ValueError(f"first_reaching: steps and values must be 1-D of one length, got {steps.shape} and {values.shape}")
    reached = steps[values >= threshold]  # NaN >= t is False
    return float(reached.min()) if reached.size else NEVER
