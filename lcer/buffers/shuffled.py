"""The sampling contract: ``sample(n)`` returns its rows in random order.

SBX's SAC draws ``batch_size * gradient_steps`` rows in one ``sample`` call and cuts them into
consecutive mini-batches. A buffer that returns its rows grouped (SB3's ``HerReplayBuffer``:
real goals first, relabelled ones after; a real part before a model part; strata in
priority order) then feeds each gradient step a mini-batch of one kind only. Every buffer
lcer ships permutes its rows, so that each consecutive slice is a fair sample of the whole.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from lcer.buffers.finite import FiniteHerMixin, check_policy

Samples = TypeVar("Samples", ReplayBufferSamples, DictReplayBufferSamples)


def permute_rows(samples: Samples, order: np.ndarray) -> Samples:
    """The same rows in the order ``order`` (a permutation of ``range(len(samples))``)."""
    index = th.as_tensor(np.asarray(order, dtype=np.int64))

    def take(value: Any) -> Any:
        if value is None:  # optional fields (SB3's n-step ``discounts``)
            return None
        if isinstance(value, dict):
            return {key: take(part) for key, part in value.items()}
        return value[index.to(value.device)]

    return type(samples)(*(take(value) for value in samples))


class ShuffledHerReplayBuffer(FiniteHerMixin, HerReplayBuffer):
    """SB3's ``HerReplayBuffer`` whose ``sample`` returns its rows in random order.

    SB3 puts the real-goal rows first and the relabelled rows after them. That is harmless
    when one call makes one mini-batch (SB3's agents), but SBX samples all gradient steps of
    a training round at once and slices the result: with 20 steps and k = 4, mini-batches
    0-3 held only real goals and 4-19 only relabelled ones. Use this class instead of
    ``HerReplayBuffer`` whenever an SBX agent samples from HER. The permutation comes from
    numpy's global generator, which SB3's ``seed=`` seeds, like the rest of SB3's sampling.

    :param nonfinite: ``"raise"`` (default) or ``"skip"`` a transition with NaN or inf
        (:mod:`lcer.buffers.finite`); the other arguments are ``HerReplayBuffer``'s.
    """

    def __init__(self, *args: Any, nonfinite: str = "raise", **kwargs: Any) -> None:
        self.nonfinite = check_policy(nonfinite)
        super().__init__(*args, **kwargs)

    def sample(  # type: ignore[override]  # SB3's HerReplayBuffer's returns dict samples too
        self, batch_size: int, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        samples = super().sample(batch_size, env=env)
        return permute_rows(samples, np.random.permutation(batch_size))  # noqa: NPY002


__all__ = ["ShuffledHerReplayBuffer", "permute_rows"]
