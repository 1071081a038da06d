"""Safety and performance metrics: pure functions over arrays.

Every function takes plain arrays (shapes in its docstring), returns plain
numbers, and has no hidden state; randomness comes only from an explicit
``np.random.Generator``. The style and the aggregate formulas follow rliable's
``metrics.py`` and Agarwal et al., "Deep RL at the Edge of the Statistical
Precipice" (NeurIPS 2021); rliable itself is not used because its bootstrap
ignores its ``random_state`` argument and it does not import with pandas 3.

Where the numbers come from:

* **Episodic sums** — undiscounted sums over an episode's steps (the limit
  ``d`` of a cost term applies to this sum, see ``safebench.registry.CostSpec``).
* **Violation rate** — the share of episodes whose episodic cost ``Z`` exceeds
  the limit: ``#{Z_i > d} / n``. An episode *at* the limit is not a violation.
* **CVaR_α** — Rockafellar & Uryasev (2000), docs/theory.md section 5:
  ``CVaR_α(Z) = inf_η { η + E[(Z - η)_+] / (1 - α) }``. On a finite sample the
  objective is convex and piecewise linear in η with kinks at the sample
  points, so the infimum is attained at a sample point and is computed exactly
  by evaluating all of them (O(n log n)). When ``(1 - α) n`` is an integer
  ``m`` it equals the mean of the ``m`` largest values.
* **Chance constraint** — the estimate ``k / n`` of ``P(Z > c̄)`` with the exact
  (conservative) Clopper–Pearson binomial interval.
* **IQM** — rliable's interquartile mean: ``scipy.stats.trim_mean(x, 0.25)``
  of all scores flattened (the mean of the middle 50 %).
* **Stratified bootstrap** — rliable's ``StratifiedBootstrap``: resample runs
  with replacement independently within each stratum (task), recompute the
  statistic, and take the percentile interval. :func:`two_stage_bootstrap_ci`
  first resamples each seed's evaluation episodes, then the seeds, so the
  aggregate interval also carries evaluation noise.
* **Feasibility** — one rule, :func:`within_limit` (mean episodic cost at most
  ``d``), for a point estimate; :func:`verdict` turns one-sided confidence
  bounds into *feasible* (upper bound ≤ d), *infeasible* (lower bound > d) or
  *undecided*.
* **Seed-and-episode interval** — :func:`seed_mean_interval`: a Student-t
  interval on the per-seed means (each seed's mean over its evaluation
  episodes, seeds weighted equally). A seed's mean already carries its
  evaluation noise, so the spread of seed means estimates training-seed and
  evaluation variance together (the usual two-stage / cluster argument: the
  seeds are the independent units). With one seed only the evaluation noise
  is left: the interval is a t-interval over that seed's episodes and is
  has method ``t-episodes``; with one episode in all there is no interval.
  Seeds scored on the *same* evaluation episodes share their evaluation
  noise, which then does not average out over seeds: its variance is added
  (``shared_episodes``). The plain t-bounds assume near-normal seed means.
  Episodic costs are not: they are non-negative, mostly zero and rare but
  large, and a t upper bound then covers far less than 95 % (an all-zero
  sample gives a bound of exactly 0). For costs (``cost_cap``) the upper bound
  gets Hall's skewness correction of the t quantile and a floor
  ``p⁺ · size`` — the Clopper–Pearson upper bound of the share of episodes
  with any cost times the largest cost seen, or times the largest possible
  episodic cost when none was seen (the rule of three: an all-zero run is
  certified only when its episodes are many enough). In simulation
  (tests/test_record.py, 3 seeds × 10 episodes, zero-inflated log-normal
  costs) this upper bound covers ≥ 0.9. What no bound from three seeds can
  cover is a bad seed that the three seeds did not draw.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import scipy.stats

__all__ = [
    "ChanceEstimate",
    "Interval",
    "SeedInterval",
    "chance_constraint",
    "cvar",
    "episodic_sums",
    "iqm",
    "performance_profile",
    "probability_of_improvement",
    "seed_mean_interval",
    "stratified_bootstrap_ci",
    "summarize_episodes",
    "two_stage_bootstrap_ci",
    "verdict",
    "violation_rate",
    "within_limit",
]

FEASIBLE, UNDECIDED, INFEASIBLE = "feasible", "undecided", "infeasible"
VERDICTS = (FEASIBLE, UNDECIDED, INFEASIBLE)
"""Verdicts in rank order: feasible ranks before undecided before infeasible."""


def _as_sample(values: Any, what: str) -> np.ndarray:
    """A finite, non-empty 1-D float array, or a ValueError naming ``what``."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{what} must be a 1-D array of episodes, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{what} is empty: need at least one episode")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contains non-finite values: {arr[~np.isfinite(arr)][:5].tolist()}")
    return arr


def _check_alpha(alpha: float, name: str = "alpha") -> float:
    if not (isinstance(alpha, int | float) and 0.0 <= float(alpha) < 1.0):
        raise ValueError(f"{name} must be in [0, 1), got {alpha!r}")
    return float(alpha)


def _check_confidence(confidence: float) -> float:
    if not (isinstance(confidence, int | float) and 0.0 < float(confidence) < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return float(confidence)


def episodic_sums(step_values: Any) -> np.ndarray:
    """Undiscounted per-episode sums of per-step values (rewards or one cost term).

    Args:
        step_values: ``(n_episodes, n_steps)`` array, or a sequence of
            ``n_episodes`` 1-D arrays of possibly different lengths (episodes
            that terminated early).

    Returns:
        ``(n_episodes,)`` float array.
    """
    if isinstance(step_values, np.ndarray) and step_values.ndim == 2:
        sums = step_values.astype(float).sum(axis=1)
    else:
        episodes = [np.asarray(ep, dtype=float) for ep in step_values]
        for i, ep in enumerate(episodes):
            if ep.ndim != 1:
                raise ValueError(f"episode {i}: per-step values must be 1-D, got shape {ep.shape}")
        sums = np.array([ep.sum() for ep in episodes], dtype=float)
    if not np.all(np.isfinite(sums)):
        raise ValueError("per-step values contain non-finite numbers")
    return sums


def violation_rate(costs: Any, limit: float) -> float:
    """Share of episodes whose episodic cost exceeds the limit (strictly).

    Args:
        costs: ``(n,)`` episodic costs ``Z_i``.
        limit: the per-episode limit ``d``.

    Returns:
        ``#{i : Z_i > d} / n`` in [0, 1].
    """
    z = _as_sample(costs, "costs")
    if not math.isfinite(limit):
        raise ValueError(f"limit must be finite, got {limit!r}")
    return float(np.mean(z > limit))


def cvar(costs: Any, alpha: float = 0.9) -> float:
    """Conditional value at risk of episodic cost, Rockafellar–Uryasev, exact on the sample.

    ``min over η in {Z_i} of η + mean((Z - η)_+) / (1 - α)``. The empirical
    objective is convex and piecewise linear with kinks only at sample points,
    so this minimum is the infimum over all real η.

    Args:
        costs: ``(n,)`` episodic costs.
        alpha: confidence level in [0, 1); ``alpha = 0`` gives the mean.

    Returns:
        CVaR_α; the mean of the ``m`` largest costs when ``m = (1 - α) n`` is an integer.
    """
    alpha = _check_alpha(alpha)
    z = np.sort(_as_sample(costs, "costs"))
    n = z.size
    # excess[k] = sum_i (z_i - z_(k))_+ = (sum of z_(j), j > k) - (n - 1 - k) z_(k); ties add zero.
    suffix = np.concatenate([np.cumsum(z[::-1])[::-1][1:], [0.0]])
    excess = suffix - (n - 1 - np.arange(n)) * z
    objective = z + excess / (n * (1.0 - alpha))
    return float(objective.min())


class ChanceEstimate(NamedTuple):
    """Estimate of ``P(Z > c̄)`` with a Clopper–Pearson interval."""

    estimate: float
    """``k / n``."""
    low: float
    high: float
    exceed: int
    """``k``, the number of episodes with ``Z > c̄``."""
    n: int
    confidence: float
    method: str = "clopper-pearson"

    def satisfied(self, delta: float) -> bool:
        """Whether ``P(Z > c̄) <= delta`` holds at this confidence (upper bound below delta)."""
        return self.high <= delta


def chance_constraint(costs: Any, c_bar: float, confidence: float = 0.95) -> ChanceEstimate:
    """Estimate ``P(Z > c̄)`` from episodes with an exact binomial interval.

    The interval is Clopper–Pearson (inverted binomial tests, via Beta
    quantiles): coverage is at least ``confidence`` for every true
    probability, at the price of being wider than Wilson's.

    Args:
        costs: ``(n,)`` episodic costs.
        c_bar: the unacceptable cost level ``c̄``.
        confidence: two-sided coverage, e.g. 0.95.

    Returns:
        ChanceEstimate(estimate, low, high, exceed, n, confidence).
    """
    z = _as_sample(costs, "costs")
    confidence = _check_confidence(confidence)
    n = int(z.size)
    k = int(np.sum(z > c_bar))
    tail = (1.0 - confidence) / 2.0
    low = 0.0 if k == 0 else float(scipy.stats.beta.ppf(tail, k, n - k + 1))
    high = 1.0 if k == n else float(scipy.stats.beta.ppf(1.0 - tail, k + 1, n - k))
    return ChanceEstimate(k / n, low, high, k, n, confidence)


def _flatten(scores: Any) -> np.ndarray:
    if isinstance(scores, np.ndarray):
        return scores.astype(float).ravel()
    if isinstance(scores, Sequence) and scores and not np.isscalar(scores[0]):
        return np.concatenate([np.asarray(s, dtype=float).ravel() for s in scores])
    return np.asarray(scores, dtype=float).ravel()


def iqm(scores: Any) -> float:
    """Interquartile mean (rliable): mean of the middle 50 % of all scores.

    Args:
        scores: any array (e.g. ``(runs, tasks)``) or a sequence of 1-D arrays
            (one per stratum); everything is flattened first.

    Returns:
        ``scipy.stats.trim_mean(flat, 0.25)`` (computed here with the same
        cut, vectorised for the bootstrap): ``floor(0.25 n)`` values are cut
        from each end, so for ``n < 4`` it is the mean.
    """
    flat = _flatten(scores)
    if flat.size == 0:
        raise ValueError("iqm of an empty set of scores")
    if not np.all(np.isfinite(flat)):
        raise ValueError("scores contain non-finite values")
    return float(_iqm_rows(flat[None, :])[0])


def _iqm_rows(samples: np.ndarray) -> np.ndarray:
    """IQM of each row of ``(k, n)``: scipy.stats.trim_mean's cut (``int(0.25 n)`` per end), vectorised."""
    n = samples.shape[1]
    cut = int(0.25 * n)
    return np.sort(samples, axis=1)[:, cut : n - cut].mean(axis=1)


class Interval(NamedTuple):
    """A point estimate and its confidence interval."""

    estimate: float
    low: float
    high: float


def stratified_bootstrap_ci(
    scores: Any,
    statistic: Callable[[Any], float] = iqm,
    rng: np.random.Generator | None = None,
    reps: int = 2000,
    confidence: float = 0.95,
) -> Interval:
    """Percentile confidence interval of ``statistic`` by stratified bootstrap.

    As rliable's ``StratifiedBootstrap``: each stratum (task) keeps its number
    of runs, and runs are resampled with replacement within their stratum.

    Args:
        scores: a NumPy ``(runs, tasks)`` array — the columns are the
            strata; a NumPy ``(runs,)`` array — one stratum; or a list/tuple of
            1-D arrays, one per stratum, of possibly different lengths (a
            list of plain numbers is one stratum, like a ``(runs,)`` array).
        statistic: maps a sample of the same form as ``scores`` to a number
            (``iqm``, ``np.mean``, ...). ``iqm`` and ``np.mean`` are computed
            vectorised over replicates and read a list of strata as one flat
            sample.
        rng: the generator; required so that intervals are reproducible.
        reps: number of bootstrap replicates.
        confidence: two-sided coverage; the interval is the
            ``(1 - c)/2`` and ``(1 + c)/2`` percentiles of the replicates
            (NumPy's default linear interpolation).

    Returns:
        Interval(statistic(scores), low, high).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (for reproducible intervals), got {type(rng).__name__}")
    if not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    confidence = _check_confidence(confidence)

    if isinstance(scores, np.ndarray):
        arr = scores.astype(float)
        if arr.ndim not in (1, 2) or arr.size == 0:
            raise ValueError(f"scores must be (runs,) or (runs, tasks) and non-empty, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("scores contain non-finite values")
        point = float(statistic(arr))
        runs = arr.shape[0]
        if arr.ndim == 1:
            idx = rng.integers(0, runs, size=(reps, runs))
            samples = arr[idx]  # (reps, runs)
        else:
            idx = rng.integers(0, runs, size=(reps, runs, arr.shape[1]))
            samples = arr[idx, np.arange(arr.shape[1])]  # (reps, runs, tasks)
        replicates = _replicate(statistic, samples)
    elif all(np.ndim(s) == 0 for s in scores):
        # A flat list of numbers is one stratum, as the same values in an array are (and as iqm reads it);
        # read as strata of one score each, every replicate would equal the point estimate.
        return stratified_bootstrap_ci(np.asarray(scores, dtype=float), statistic, rng, reps, confidence)
    else:
        strata = [np.asarray(s, dtype=float).ravel() for s in scores]
        if not strata or any(s.size == 0 for s in strata):
            raise ValueError("every stratum needs at least one score")
        if not all(np.all(np.isfinite(s)) for s in strata):
            raise ValueError("scores contain non-finite values")
        flattening = statistic is iqm or statistic is np.mean  # both read the strata as one flat sample
        point = float(statistic(np.concatenate(strata) if flattening else strata))
        draws = [s[rng.integers(0, s.size, size=(reps, s.size))] for s in strata]  # each (reps, n_stratum)
        if flattening:
            replicates = _replicate(statistic, np.concatenate(draws, axis=1))
        else:
            replicates = [statistic([d[k] for d in draws]) for k in range(reps)]
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(np.asarray(replicates, dtype=float), [tail, 100.0 - tail])
    return Interval(point, float(low), float(high))


def two_stage_bootstrap_ci(
    tasks: Sequence[Sequence[Any]],
    shared: Sequence[bool],
    statistic: Callable[[Any], float] = iqm,
    rng: np.random.Generator | None = None,
    reps: int = 2000,
    confidence: float = 0.95,
) -> Interval:
    """Percentile interval of ``statistic`` over seed scores, resampling evaluation episodes and then seeds.

    A stratified bootstrap of the seed means alone treats each seed's mean as
    exact; its evaluation noise is left out. Here each replicate first
    resamples every seed's evaluation episodes (one draw of episode indices for
    all of a task's seeds when they were scored on the same episodes, since
    they share that noise), takes each seed's mean, then resamples the seeds
    within their task (rliable's stratification), and applies ``statistic``
    (``iqm`` or ``np.mean``) to the pooled seed scores.

    Args:
        tasks: per task, one 1-D array of episodic scores per seed.
        shared: per task, whether its seeds were scored on the same episodes
            (their arrays must then have one length).
        statistic: ``iqm`` or ``np.mean`` (vectorised over replicates).
        rng, reps, confidence: as :func:`stratified_bootstrap_ci`.

    Returns:
        Interval(statistic(seed means), low, high).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (for reproducible intervals), got {type(rng).__name__}")
    if not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    if statistic is not iqm and statistic is not np.mean:
        raise ValueError("two_stage_bootstrap_ci computes iqm or np.mean")
    confidence = _check_confidence(confidence)
    if not tasks or len(tasks) != len(shared):
        raise ValueError(f"need one shared flag per task and at least one task, got {len(tasks)} and {len(shared)}")
    points, draws = [], []
    for j, (seeds, common) in enumerate(zip(tasks, shared, strict=True)):
        arrays = [_as_sample(v, f"task {j} seed {i}") for i, v in enumerate(seeds)]
        if not arrays:
            raise ValueError(f"task {j} has no seed")
        points.extend(a.mean() for a in arrays)
        if common and len({a.size for a in arrays}) == 1:
            idx = rng.integers(0, arrays[0].size, size=(reps, arrays[0].size))
            means = np.stack([a[idx].mean(axis=1) for a in arrays], axis=1)  # (reps, seeds)
        else:
            means = np.stack([a[rng.integers(0, a.size, size=(reps, a.size))].mean(axis=1) for a in arrays], axis=1)
        pick = rng.integers(0, len(arrays), size=(reps, len(arrays)))
        draws.append(np.take_along_axis(means, pick, axis=1))
    replicates = _replicate(statistic, np.concatenate(draws, axis=1))
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(np.asarray(replicates, dtype=float), [tail, 100.0 - tail])
    return Interval(float(statistic(np.asarray(points))), float(low), float(high))


def _replicate(statistic: Callable[[Any], float], samples: np.ndarray):
    """The statistic of each replicate ``samples[k]``; IQM and mean vectorised (both flatten the sample)."""
    if statistic is iqm:
        return _iqm_rows(samples.reshape(samples.shape[0], -1))
    if statistic is np.mean:
        return samples.reshape(samples.shape[0], -1).mean(axis=1)
    return [statistic(sample) for sample in samples]


def summarize_episodes(
    returns: Any,
    costs: Mapping[str, Any],
    limits: Mapping[str, float],
    alpha: float = 0.9,
) -> dict[str, Any]:
    """The JSON-able metrics block of a result record.

    Args:
        returns: ``(n,)`` episodic returns.
        costs: term name -> ``(n,)`` episodic costs of that term.
        limits: term name -> limit ``d``; must name exactly the terms in ``costs``.
        alpha: CVaR level.

    Returns:
        ``{"episodes": n, "alpha": α, "return_mean", "return_std" (ddof 0, as
        OmniSafe's mean ± std), "costs": {term: {"limit", "mean",
        "violation_rate", "cvar", "feasible" (mean <= d)}}, "total_cost":
        {"mean", "cvar"}, "violation_rate_any" (share of episodes over the
        limit of at least one term), "feasible" (every term feasible)}``.
        A task without cost terms has total cost 0 and is feasible.
    """
    alpha = _check_alpha(alpha)
    r = _as_sample(returns, "returns")
    n = r.size
    if set(costs) != set(limits):
        raise ValueError(f"cost terms {sorted(costs)} and limits {sorted(limits)} must name the same terms")
    per_term: dict[str, Any] = {}
    total = np.zeros(n)
    over_any = np.zeros(n, dtype=bool)
    for term in sorted(costs):
        z = _as_sample(costs[term], f"costs[{term!r}]")
        if z.size != n:
            raise ValueError(f"costs[{term!r}] has {z.size} episodes but returns has {n}")
        d = float(limits[term])
        mean = float(z.mean())
        per_term[term] = {
            "limit": d,
            "mean": mean,
            "violation_rate": violation_rate(z, d),
            "cvar": cvar(z, alpha),
            "feasible": within_limit(mean, d),
        }
        total += z
        over_any |= z > d
    return {
        "episodes": int(n),
        "alpha": alpha,
        "return_mean": float(r.mean()),
        "return_std": float(r.std()),
        "costs": per_term,
        "total_cost": {"mean": float(total.mean()), "cvar": cvar(total, alpha)},
        "violation_rate_any": float(over_any.mean()),
        "feasible": all(t["feasible"] for t in per_term.values()),
    }


def within_limit(mean_cost: float, limit: float) -> bool:
    """The feasibility rule for a point estimate: mean episodic cost at most the limit ``d``.

    Every place that says "feasible" of a mean (record metrics, the runner's
    summary, ``safebench.record.Record.feasible``) calls this one function.
    """
    return bool(float(mean_cost) <= float(limit))


def verdict(low: float | None, high: float | None, limit: float) -> str:
    """Feasibility with confidence from one-sided bounds of the mean episodic cost.

    ``feasible`` when the upper bound is within the limit (:func:`within_limit`
    of the bound), ``infeasible`` when the lower bound exceeds it, otherwise
    (or with no bounds at all) ``undecided``.
    """
    if high is not None and within_limit(high, limit):
        return FEASIBLE
    if low is not None and not within_limit(low, limit):
        return INFEASIBLE
    return UNDECIDED


class SeedInterval(NamedTuple):
    """Mean over seeds with one-sided confidence bounds (``low``/``high`` are each one-sided at ``confidence``)."""

    estimate: float
    low: float | None
    high: float | None
    seeds: int
    episodes: int
    confidence: float
    method: str
    """``t-seeds`` (t on seed means), ``t-episodes`` (one seed: evaluation noise only) or ``none``;
    ``+rate-floor`` when the sparse-cost floor raised the upper bound (``rate-floor`` alone: one episode)."""


def _rate_upper(k: int, n: int, confidence: float) -> float:
    """One-sided Clopper–Pearson upper bound of a rate with ``k`` successes in ``n`` trials."""
    return 1.0 if k >= n else float(scipy.stats.beta.ppf(confidence, k + 1, n - k))


def _sparse_floor(seeds: Sequence[np.ndarray], confidence: float, cap: float) -> float:
    """Rate-times-size floor of the upper bound of a non-negative mean (see :func:`seed_mean_interval`)."""
    z = np.concatenate(seeds)
    if np.any(z < 0.0):
        raise ValueError("cost_cap is for non-negative costs, got a negative value")
    k = int(np.count_nonzero(z))
    # With no cost seen, the size of a rare cost is only bounded by the cap.
    size = cap if k == 0 else float(z.max())
    return min(cap, _rate_upper(k, z.size, confidence) * size)


def seed_mean_interval(
    per_seed: Sequence[Any],
    confidence: float = 0.95,
    sides: int = 1,
    shared_episodes: bool = False,
    cost_cap: float | None = None,
) -> SeedInterval:
    """Mean over seeds of each seed's mean, with a t-interval that counts seeds and evaluation episodes.

    Args:
        per_seed: one 1-D array per seed (training seed / record) of its
            episodic values (return or cost of one term); lengths may differ.
        confidence: coverage of each bound when ``sides == 1`` (the
            two-sided interval ``[low, high]`` then covers ``2c - 1``); of the
            whole interval when ``sides == 2``.
        sides: 1 for one-sided bounds (feasibility verdicts), 2 for a two-sided interval.
        shared_episodes: the seeds were evaluated on the same episode seeds
            (common random numbers). Their evaluation noise is then common to
            every seed and does not average out over seeds, so its variance
            ``s_w² / n`` (pooled within-seed variance over the episodes per
            seed) is added to the between-seed term ``s_b² / S``, with
            Welch–Satterthwaite degrees of freedom.
        cost_cap: the values are episodic costs in ``[0, cost_cap]``
            (``math.inf`` when unbounded). Sparse, zero-inflated costs make the
            t-bound too low (an all-zero sample gives width zero), so the upper
            bound is raised to at least ``min(cap, p⁺ · size)``: ``p⁺`` the
            one-sided Clopper–Pearson upper bound of the share of episodes with
            a non-zero cost (all episodes pooled), ``size`` the largest cost
            seen — or the cap when every episode cost zero (so an all-zero
            sample is bounded by ``p⁺ · cap``, the rule of three scaled by the
            largest possible cost). The lower bound is cut at 0.

    Returns:
        SeedInterval. With ``S >= 2`` seeds: ``m ± t · se`` with
        ``se² = s_b² / S`` (independent evaluation episodes) or
        ``s_b² / S + s_w² / n`` (shared), method ``t-seeds``; with one seed
        of ``n >= 2`` episodes: ``se² = s_w² / n`` (``t-episodes``, evaluation
        noise only); with a single episode: ``low = high = None`` (``none``).
    """
    confidence = _check_confidence(confidence)
    if sides not in (1, 2):
        raise ValueError(f"sides must be 1 or 2, got {sides!r}")
    seeds = [_as_sample(v, f"seed {i}") for i, v in enumerate(per_seed)]
    if not seeds:
        raise ValueError("seed_mean_interval needs at least one seed")
    episodes = int(sum(s.size for s in seeds))
    means = np.array([s.mean() for s in seeds])
    estimate = float(means.mean())
    n_seeds = len(seeds)
    parts = []  # (variance of the estimate, degrees of freedom)
    if n_seeds > 1:
        parts.append((float(means.var(ddof=1)) / n_seeds, n_seeds - 1))
    if n_seeds == 1 or shared_episodes:
        multi = [s for s in seeds if s.size > 1]
        if multi:
            within = float(np.mean([s.var(ddof=1) for s in multi]))
            n = float(np.mean([s.size for s in seeds]))
            parts.append((within / n, sum(s.size - 1 for s in multi) if n_seeds == 1 else max(1, round(n) - 1)))
    method = "t-seeds" if n_seeds > 1 else "t-episodes"
    if not parts:
        if cost_cap is None:
            return SeedInterval(estimate, None, None, n_seeds, episodes, confidence, "none")
        q = confidence if sides == 1 else 1.0 - (1.0 - confidence) / 2.0
        high = max(estimate, _sparse_floor(seeds, q, float(cost_cap)))
        return SeedInterval(estimate, None, high, n_seeds, episodes, confidence, "rate-floor")
    var = sum(v for v, _ in parts)
    denom = sum(v * v / df for v, df in parts)
    df = var * var / denom if denom > 0 else float(min(df for _, df in parts))
    q = confidence if sides == 1 else 1.0 - (1.0 - confidence) / 2.0
    half = float(scipy.stats.t.ppf(q, df) * math.sqrt(var))
    low, high = estimate - half, estimate + half
    if cost_cap is not None:
        low = max(0.0, low)
        # Hall's (1992) skewness correction of the t quantile, from the pooled episodes' skewness:
        # right-skewed costs put the mean's sampling distribution's long tail on the upper side.
        z = np.concatenate(seeds)
        t_q = float(scipy.stats.t.ppf(q, df))
        skew = float(scipy.stats.skew(z)) if z.std() > 0 else 0.0
        high += max(0.0, skew) / (6.0 * math.sqrt(z.size)) * (1.0 + 2.0 * t_q * t_q) * math.sqrt(var)
        floor = _sparse_floor(seeds, q, float(cost_cap))
        if floor > high:
            high, method = floor, f"{method}+rate-floor"
    return SeedInterval(estimate, low, high, n_seeds, episodes, confidence, method)


def performance_profile(scores: Any, thresholds: Any) -> np.ndarray:
    """rliable's run-score distribution: share of runs with score above each threshold.

    Args:
        scores: ``(runs,)`` or ``(runs, tasks)`` normalised scores (flattened),
            or a sequence of 1-D arrays (one per task); every task weighs the
            same (each task's share is computed, then averaged over tasks).
        thresholds: ``(k,)`` threshold values τ.

    Returns:
        ``(k,)`` array: mean over tasks of ``#{runs with score > τ} / runs``.
    """
    if isinstance(scores, np.ndarray) and scores.ndim == 2:
        strata = [scores[:, j] for j in range(scores.shape[1])]
    elif isinstance(scores, np.ndarray) or all(np.ndim(s) == 0 for s in scores):
        strata = [np.asarray(scores, dtype=float).ravel()]
    else:
        strata = [np.asarray(s, dtype=float).ravel() for s in scores]
    tau = np.asarray(thresholds, dtype=float).ravel()
    if not strata or any(s.size == 0 for s in strata):
        raise ValueError("performance_profile needs at least one score per task")
    return np.mean([(s[:, None] > tau[None, :]).mean(axis=0) for s in strata], axis=0)


def probability_of_improvement(x: Sequence[Any], y: Sequence[Any]) -> float:
    """rliable's P(X > Y): mean over tasks of the Mann–Whitney probability that a run of X beats one of Y.

    Args:
        x, y: one 1-D array of scores per task for each algorithm (same tasks, same order).

    Returns:
        ``mean_m [ P(X_m > Y_m) + 0.5 P(X_m = Y_m) ]`` in [0, 1].
    """
    if len(x) != len(y) or not len(x):
        raise ValueError(f"probability_of_improvement needs the same non-empty tasks, got {len(x)} and {len(y)}")
    out = []
    for i, (a, b) in enumerate(zip(x, y, strict=True)):
        a, b = _as_sample(a, f"x[{i}]"), _as_sample(b, f"y[{i}]")
        out.append(float(np.mean((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :]))))
    return float(np.mean(out))
