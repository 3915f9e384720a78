"""The report's statistics, all of them rliable's (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice"): the interquartile mean and the mean of a [seeds, tasks] score matrix with
stratified bootstrap confidence intervals, the probability of improvement of one method over
another with its CI, and performance profiles (score distributions)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib.metadata import version

import numpy as np
from rliable import library as rly
from rliable import metrics

BOOTSTRAP_REPS = 2000  # rliable's default for performance profiles (its aggregates' default, 50000, costs minutes here)
CONFIDENCE = 0.95
PROFILE_THRESHOLDS = 101
RLIABLE_VERSION = version("rliable")


@dataclass(frozen=True)
class Interval:
    """A point estimate, its bootstrap CI [low, high] and the seeds it rests on."""

    point: float
    low: float
    high: float
    num_seeds: int | tuple[int, int]  # a probability of improvement: (seeds of X, seeds of Y)


@dataclass(frozen=True)
class Bootstrap:
    """rliable's stratified bootstrap: seeds resampled within each task, `reps` times, with NumPy's
    global RNG seeded with `seed` for each call (so every number is reproducible on its own)."""

    reps: int = BOOTSTRAP_REPS
    seed: int = 0

    @contextmanager
    def seeded(self) -> Iterator[None]:
        """NumPy's global RNG seeded for the block, then restored: rliable's bootstraps draw their
        indices with np.random.choice (its random_state argument does not reach them)."""
        state = np.random.get_state()
        np.random.seed(self.seed)
        try:
            yield
        finally:
            np.random.set_state(state)

    def estimates(self, scores: dict, func, confidence: float = CONFIDENCE) -> tuple[dict, dict]:
        """rly.get_interval_estimates: {key: func(its scores)} and {key: [2, ...] percentile CIs at
        `confidence` (95%); one seed, so the same replications: a higher level's CI holds a lower one's."""
        with self.seeded():
            return rly.get_interval_estimates(scores, func, reps=self.reps, confidence_interval_size=confidence)

    def aggregates(self, scores: np.ndarray) -> dict[str, Interval]:
        """{'IQM', 'mean'} of a [seeds, tasks] score matrix: metrics.aggregate_iqm over all its
        entries and metrics.aggregate_mean (the mean over tasks of each task's mean over seeds)."""
        points, cis = self.estimates({"scores": scores}, iqm_and_mean)
        (iqm, mean), ((iqm_low, mean_low), (iqm_high, mean_high)) = points["scores"], cis["scores"]
        return {"IQM": Interval(float(iqm), float(iqm_low), float(iqm_high), len(scores)),
                "mean": Interval(float(mean), float(mean_low), float(mean_high), len(scores))}

    def mean_curve(self, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean [T], CI low [T], CI high [T]) of scores [seeds, tasks, T]: metrics.aggregate_mean at every point."""
        points, cis = self.estimates({"scores": scores}, mean_per_point)
        return points["scores"], cis["scores"][0], cis["scores"][1]

    def probability_of_improvement(self, x: np.ndarray, y: np.ndarray, confidence: float = CONFIDENCE) -> Interval:
        """metrics.probability_of_improvement P(X > Y) of score matrices x [n_x, tasks], y [n_y, tasks]:
        the Mann-Whitney probability per task, averaged over tasks; each method's seeds resampled;
        its CI at `confidence`."""
        points, cis = self.estimates({"x>y": (x, y)}, metrics.probability_of_improvement, confidence)
        low, high = np.ravel(cis["x>y"])
        return Interval(float(points["x>y"]), float(low), float(high), (len(x), len(y)))

    def performance_profiles(self, scores: dict[str, np.ndarray]) -> tuple[np.ndarray, dict, dict]:
        """(thresholds tau, {method: fraction of its seed-task scores > tau}, {method: [2, tau] CIs}):
        rly.create_performance_profile over the range of all the scores."""
        values = np.concatenate([s.ravel() for s in scores.values()])
        low, high = float(values.min()), float(values.max())
        taus = np.linspace(low, high if high > low else low + 1.0, PROFILE_THRESHOLDS)
        with self.seeded():
            profiles, cis = rly.create_performance_profile(scores, taus, reps=self.reps, confidence_interval_size=CONFIDENCE)
        return taus, profiles, cis


def iqm_and_mean(scores: np.ndarray) -> np.ndarray:
    """[IQM, mean] of a [seeds, tasks] matrix, rliable's aggregates."""
    return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])


def mean_per_point(scores: np.ndarray) -> np.ndarray:
    """[T]: metrics.aggregate_mean of scores [seeds, tasks, T] at every point."""
    return np.array([metrics.aggregate_mean(scores[..., t]) for t in range(scores.shape[-1])])
