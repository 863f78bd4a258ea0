"""lcer: Local Cluster Experience Replay replay buffers for Stable-Baselines3 and SBX.

Everything a user needs is importable from here: the buffers (LCER, NMER, their HER forms,
PER, MBPO, shuffled HER, NaN-checked uniform; ``episode_end_insert`` of any of the flat
ones), the goal normalizer for HER, the agents that
need their own training step (PER SAC in SBX and SB3) and MBPO's callback, and the entry
points of ``lcer train``, ``lcer suite`` and ``lcer report``. Each name loads its module on
first use, so ``import lcer`` costs nothing until a buffer is asked for. ``PERSAC``,
``TorchPERSAC``, ``run_suite`` and ``write_report`` (SBX and JAX are heavy imports) are
importable from here but not in ``__all__``; the API reference documents them in their
modules.

.. include:: ../docs/use-in-your-code.md
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # for type checkers and IDEs; at run time each name loads on first use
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

# Every public name and the module it lives in. Nothing loads at ``import lcer``: the buffers
# pull in Stable-Baselines3, PyTorch and scikit-learn (about 3 s), which the command line's
# help, errors, ``suite status`` and ``report`` do not need.
_HOMES = {
    "FiniteReplayBuffer": "lcer.buffers.finite",
    "HerLCERReplayBuffer": "lcer.buffers.her",
    "HerMBPOReplayBuffer": "lcer.buffers.mbpo",
    "HerMixupReplayBuffer": "lcer.buffers.her",
    "HerNMERReplayBuffer": "lcer.buffers.her",
    "LCERReplayBuffer": "lcer.buffers.lcer",
    "MBPOCallback": "lcer.mbpo.callback",
    "MBPOReplayBuffer": "lcer.buffers.mbpo",
    "MixupReplayBuffer": "lcer.buffers.base",
    "MixupStrategy": "lcer.buffers.strategy",
    "NMERReplayBuffer": "lcer.buffers.nmer",
    "NonFiniteTransitionError": "lcer.buffers.finite",
    "PrioritizedReplayBuffer": "lcer.buffers.per",
    "SharedGoalVecNormalize": "lcer.normalization",
    "ShuffledHerReplayBuffer": "lcer.buffers.shuffled",
    "StorageView": "lcer.buffers.strategy",
    "episode_end_insert": "lcer.buffers.episodic",
    "resume": "lcer.training",
    "termination_fn_for": "lcer.termination",
    "train": "lcer.training",
    # not in __all__: SBX / JAX and the experiment tools, documented in their modules
    "PERSAC": "lcer.agents.per_sbx",
    "TorchPERSAC": "lcer.agents.per_sb3",
    "run_suite": "lcer.experiments.suite",
    "write_report": "lcer.reporting.report",
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'lcer' has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOMES[name]), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOMES))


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
