"""lcer: Local Cluster Experience Replay replay buffers for Stable-Baselines3 and SBX.

Everything a user needs is importable from here: the buffers (LCER, NMER, their HER forms,
PER, MBPO, shuffled HER, NaN-checked uniform; ``episode_end_insert`` of any of the flat
ones), the goal normalizer for HER, the agents that
need their own training step (PER SAC in SBX and SB3) and MBPO's callback, and the entry
points of ``lcer train``, ``lcer suite`` and ``lcer report``. ``PERSAC``, ``TorchPERSAC``,
``run_suite`` and ``write_report`` load on first use (SBX and JAX are heavy imports), so
they are importable from here but not in ``__all__``; the API reference documents them in
their modules.

.. include:: ../docs/use-in-your-code.md
"""

from __future__ import annotations

from typing import Any

from lcer.buffers.base import MixupReplayBuffer
from lcer.buffers.episodic import episode_end_insert
from lcer.buffers.finite import FiniteReplayBuffer, NonFiniteTransitionError
from lcer.buffers.her import HerLCERReplayBuffer, HerMixupReplayBuffer, HerNMERReplayBuffer
from lcer.buffers.lcer import LCERReplayBuffer
from lcer.buffers.mbpo import HerMBPOReplayBuffer, MBPOReplayBuffer
from lcer.buffers.nmer import NMERReplayBuffer
from lcer.buffers.per import PrioritizedReplayBuffer
from lcer.buffers.shuffled import ShuffledHerReplayBuffer
from lcer.buffers.strategy import MixupStrategy, StorageView
from lcer.mbpo.callback import MBPOCallback
from lcer.normalization import SharedGoalVecNormalize
from lcer.termination import termination_fn_for
from lcer.training import resume, train

_LAZY = {
    "PERSAC": "lcer.agents.per_sbx:PERSAC",  # SBX / JAX
    "TorchPERSAC": "lcer.agents.per_sb3:TorchPERSAC",
    "run_suite": "lcer.experiments.suite:run_suite",
    "write_report": "lcer.reporting.report:write_report",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from lcer.registry import load

        return load(_LAZY[name])
    raise AttributeError(f"module 'lcer' has no attribute {name!r}")


__all__ = [
    "FiniteReplayBuffer",
    "HerLCERReplayBuffer",
    "HerMBPOReplayBuffer",
    "HerMixupReplayBuffer",
    "HerNMERReplayBuffer",
    "LCERReplayBuffer",
    "MBPOCallback",
    "MBPOReplayBuffer",
    "MixupReplayBuffer",
    "MixupStrategy",
    "NMERReplayBuffer",
    "NonFiniteTransitionError",
    "PrioritizedReplayBuffer",
    "SharedGoalVecNormalize",
    "ShuffledHerReplayBuffer",
    "StorageView",
    "episode_end_insert",
    "resume",
    "termination_fn_for",
    "train",
]
__version__ = "0.1.0"
