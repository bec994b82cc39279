"""Gray-uncertainty models: observation corruptions used by the paper's noise experiments.

Every wrapper draws from its own generator, seeded by ``reset(seed=...)`` (independently of the wrapped env's
generator, so the env's own randomness is unchanged), and corrupts only the state part of the observation: the
task entries of an ``oracle=True`` observation, the task itself and the reward are never touched.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class _ObservationCorruption(gym.ObservationWrapper):
    """Shared machinery: a private seeded generator and the slice of the observation that may be corrupted."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"{type(self).__name__} needs a 1-D Box observation space, got {space}")
        self._n_state_dims = space.shape[0] - getattr(env.unwrapped, "n_oracle_dims", 0)
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self._start_episode()
        return super().reset(seed=seed, options=options)

    def _start_episode(self) -> None:
        """Hook for wrappers with per-episode state."""

    def observation(self, observation: np.ndarray) -> np.ndarray:
        corrupted = np.array(observation, copy=True)
        corrupted[: self._n_state_dims] = self._corrupt(corrupted[: self._n_state_dims])
        return corrupted

    def _corrupt(self, state: np.ndarray) -> np.ndarray:
        raise NotImplementedError


def _check_std(std: float) -> float:
    std = float(std)
    if not np.isfinite(std) or std <= 0.0:
        raise ValueError(f"std must be a finite positive number, got {std}")
    return std


class GaussianObservationNoise(_ObservationCorruption):
    """Add ``N(0, std^2)`` noise to every observation (the paper's per-step noise test).

    :param env: the environment to wrap (1-D Box observations)
    :param std: standard deviation of the noise, > 0
    """

    def __init__(self, env: gym.Env, std: float) -> None:
        super().__init__(env)
        self.std = _check_std(std)

    def _corrupt(self, state: np.ndarray) -> np.ndarray:
        return state + self._rng.normal(0.0, self.std, size=state.shape)


class RandomStrideObservationNoise(_ObservationCorruption):
    """Add ``N(0, std^2)`` noise on bursts of steps separated by random strides (the paper's second noise test).

    Each episode starts with a clean stretch whose length is drawn uniformly from ``stride_range`` (both ends
    included); then ``burst_length`` consecutive observations are noisy, then a new clean stretch is drawn, and so
    on. The reset observation is step 0.

    :param env: the environment to wrap (1-D Box observations)
    :param std: standard deviation of the noise, > 0
    :param stride_range: ``(min, max)`` length of the clean stretches, ``0 <= min <= max``
    :param burst_length: number of noisy observations in each burst, >= 1
    """

    def __init__(
        self, env: gym.Env, std: float, stride_range: tuple[int, int] = (5, 20), burst_length: int = 1
    ) -> None:
        super().__init__(env)
        self.std = _check_std(std)
        low, high = (int(v) for v in stride_range)
        if not 0 <= low <= high:
            raise ValueError(f"stride_range must satisfy 0 <= min <= max, got {stride_range}")
        if int(burst_length) < 1:
            raise ValueError(f"burst_length must be >= 1, got {burst_length}")
        self.stride_range = (low, high)
        self.burst_length = int(burst_length)
        self._clean_left = 0
        self._noisy_left = 0

    def _start_episode(self) -> None:
        self._draw_stride()

    def _draw_stride(self) -> None:
        self._clean_left = int(self._rng.integers(self.stride_range[0], self.stride_range[1] + 1))
        self._noisy_left = self.burst_length

    def _corrupt(self, state: np.ndarray) -> np.ndarray:
        if self._clean_left > 0:
            self._clean_left -= 1
            return state
        self._noisy_left -= 1
        if self._noisy_left == 0:
            self._draw_stride()
        return state + self._rng.normal(0.0, self.std, size=state.shape)


class ObservationDropout(_ObservationCorruption):
    """Sensor failure: each coordinate of each observation is zeroed independently with probability ``p``.

    :param env: the environment to wrap (1-D Box observations)
    :param p: drop probability, in ``[0, 1]``
    """

    def __init__(self, env: gym.Env, p: float) -> None:
        super().__init__(env)
        p = float(p)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must lie in [0, 1], got {p}")
        self.p = p

    def _corrupt(self, state: np.ndarray) -> np.ndarray:
        return np.where(self._rng.random(state.shape) < self.p, 0.0, state)
