"""The walking standard of LaikagoWalk: what counts as a learned walk, judged per episode.

An evaluation episode walks when it lasts the whole episode without a fall, ends at least
`min_forward_distance` ahead of its start along the desired direction, never strays more than
`max_y_deviation` from the start line, and keeps its centre of mass in a band (max - min height
over the episode) of at most `max_com_band`.

The zero-residual 3 Hz generator (a zero action) walks 2.9-4.1 m in 600 steps in MJX (3.0-3.8 m
in PyBullet; 100 episodes, docs/sim2sim.md), so the distance fails it in every episode: 6 m is
1.8 times its mean. It drifts 0.04-1.5 m off the line, so the 0.3 m line fails it in some. A seed walks once at least `WALKING_RATE_TO_WALK` of its evaluation episodes (at least
`MIN_EPISODES`, each from a fresh start state) pass; its "time to walk" is the first evaluation
at which it does.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable

import numpy as np

from retd3_jax import robot


@dataclasses.dataclass(frozen=True)
class WalkingStandard:
    episode_length: int = robot.EPISODE_STEPS  # steps an episode must last (the env's episode_length)
    min_forward_distance: float = 6.0  # m along the desired direction, at the episode's end
    max_y_deviation: float = 0.3  # m, max |distance from the start line| over the episode
    max_com_band: float = 0.04  # m, max - min centre-of-mass height over the episode

    def for_length(self, episode_length: int) -> "WalkingStandard":
        """The same thresholds for episodes of another length (an env configured shorter or longer)."""
        return dataclasses.replace(self, episode_length=int(episode_length))


WALKING_STANDARD = WalkingStandard()
WALKING_RATE_TO_WALK = 0.9  # fraction of a seed's evaluation episodes that must walk
MIN_EPISODES = 16  # evaluation episodes per seed the rate is meant over


def episodes_walk(length, forward_distance, y_deviation, com_band,
                  standard: WalkingStandard = WALKING_STANDARD) -> np.ndarray:
    """Elementwise over arrays of any one shape (e.g. [seeds, episodes]): which episodes walk.

    `y_deviation` is the episode's max |y|; NaN in any measure (an episode with no step) fails."""
    length, forward_distance, y_deviation, com_band = (
        np.asarray(x, dtype=np.float64) for x in (length, forward_distance, y_deviation, com_band))
    return ((length >= standard.episode_length)
            & (forward_distance >= standard.min_forward_distance)
            & (np.abs(y_deviation) <= standard.max_y_deviation)
            & (com_band <= standard.max_com_band))


def episode_walks(length: float, forward_distance: float, y_deviation: float, com_band: float,
                  standard: WalkingStandard = WALKING_STANDARD) -> bool:
    """Whether one episode meets `standard` (see `episodes_walk`)."""
    return bool(episodes_walk(length, forward_distance, y_deviation, com_band, standard))


def walking_rate(walks: np.ndarray) -> np.ndarray:
    """Fraction of episodes that walk along the last axis ([seeds, episodes] -> [seeds])."""
    return np.mean(np.asarray(walks, dtype=np.float64), axis=-1)


def seed_walks(rate: float) -> bool:
    """Whether a seed whose evaluation had walking rate `rate` counts as walking (NaN: no)."""
    return bool(np.asarray(rate, dtype=np.float64) >= WALKING_RATE_TO_WALK)


def time_to_walk(evaluations: Iterable[tuple[float, float]]) -> int | None:
    """The env steps of a seed's first evaluation with walking rate >= WALKING_RATE_TO_WALK, from
    its (env_steps, walking_rate) evaluations in any order; None if none reached it."""
    reached = [steps for steps, rate in evaluations if seed_walks(rate)]
    return int(min(reached)) if reached else None
