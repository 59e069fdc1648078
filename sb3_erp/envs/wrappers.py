"""Observation padding onto a shared, named layout.

A *layout* is an ordered mapping from segment name to width, e.g. the 2-DoF reacher's
``{"cos": 2, "sin": 2, "target": 2, "qvel": 2, "fingertip_to_target": 2}``. Padding a source layout
onto a wider target layout puts each source segment at the start of the target segment of the same
name and fills the rest with ``fill_value`` (zeros, as the paper does). So the target and fingertip
entries sit at the same index for every arm, and the slots of missing links are zero. A segment
missing from the source is all fill.
"""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box


def padding_index(source: Mapping[str, int], target: Mapping[str, int]) -> np.ndarray:
    """Indices into the padded vector at which the source entries land, in source order.

    :param source: the layout of the observations to pad.
    :param target: the layout to pad onto; must hold every source segment, at least as wide.
    :return: an integer array of length ``sum(source.values())``.
    """
    unknown = [name for name in source if name not in target]
    if unknown:
        raise ValueError(f"source layout segments {unknown} are not in the target layout {list(target)}")
    too_wide = {name: (width, target[name]) for name, width in source.items() if width > target[name]}
    if too_wide:
        raise ValueError(f"source segments wider than the target layout (source, target): {too_wide}")
    starts: dict[str, int] = {}
    offset = 0
    for name, width in target.items():
        starts[name] = offset
        offset += width
    return np.concatenate([np.arange(starts[name], starts[name] + width) for name, width in source.items()]).astype(np.int64)


class PadObservation(gym.ObservationWrapper):
    """Pad a Box observation from ``source_layout`` onto ``target_layout``, segment by segment.

    :param env: environment with a flat Box observation space.
    :param target_layout: layout to pad onto (ordered segment name -> width).
    :param source_layout: layout of ``env``'s observations; defaults to ``env.unwrapped.observation_layout``.
    :param fill_value: value of the padded entries.
    """

    def __init__(
        self,
        env: gym.Env,
        target_layout: Mapping[str, int],
        source_layout: Mapping[str, int] | None = None,
        fill_value: float = 0.0,
    ) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, Box) or len(space.shape) != 1:
            raise TypeError(f"PadObservation needs a flat Box observation space, got {space}")
        if source_layout is None:
            source_layout = getattr(env.unwrapped, "observation_layout", None)
            if source_layout is None:
                raise ValueError("pass source_layout: the environment has no observation_layout attribute")
        if sum(source_layout.values()) != space.shape[0]:
            raise ValueError(
                f"source layout {dict(source_layout)} has {sum(source_layout.values())} values, "
                f"observations have {space.shape[0]}"
            )
        self.source_layout = dict(source_layout)
        self.target_layout = dict(target_layout)
        self._index = padding_index(self.source_layout, self.target_layout)
        self._width = sum(self.target_layout.values())
        self._fill = fill_value
        # Padded slots are unbounded so arms padded onto one layout share one observation space.
        low = np.full(self._width, -np.inf, dtype=space.dtype)
        high = np.full(self._width, np.inf, dtype=space.dtype)
        low[self._index], high[self._index] = space.low, space.high
        self.observation_space = Box(low=low, high=high, dtype=space.dtype)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        padded = np.full(self._width, self._fill, dtype=self.observation_space.dtype)
        padded[self._index] = observation
        return padded
