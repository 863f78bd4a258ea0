"""The one interpolation step shared by LCER-RM, LCER-CC and NMER (pure functions)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Transitions(NamedTuple):
    """A batch of raw (unnormalized) transitions, one row each; ``rewards`` is ``(B,)``."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray


def mixup(a: Transitions, b: Transitions, lam: np.ndarray) -> Transitions:
    """``x = lam * b + (1 - lam) * a`` for obs, action and reward, one ``lam`` per row.

    The next state is rebuilt from the interpolated state delta, ``s' = s + delta`` with
    ``delta = lam * (s'_b - s_b) + (1 - lam) * (s'_a - s_a)``, as in the thesis' code. With one
    shared ``lam`` this equals interpolating ``s'`` directly, up to rounding; keeping the delta
    form makes the dynamics prior explicit. A row mixed with itself comes back unchanged.
    """
    lam = np.asarray(lam).reshape(-1, 1)
    obs = a.observations + lam * (b.observations - a.observations)
    actions = a.actions + lam * (b.actions - a.actions)
    rewards = a.rewards + lam[:, 0] * (b.rewards - a.rewards)
    delta_a = a.next_observations - a.observations
    delta_b = b.next_observations - b.observations
    # s + delta, arranged as s'_a + lam * (...) so that a == b returns s'_a bit for bit
    next_obs = a.next_observations + lam * ((b.observations - a.observations) + (delta_b - delta_a))
    return Transitions(obs, actions, rewards, next_obs)
