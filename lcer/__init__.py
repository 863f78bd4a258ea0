"""lcer: Local Cluster Experience Replay replay buffers for Stable-Baselines3 and SBX."""

from lcer.buffers.lcer import LCERReplayBuffer
from lcer.buffers.nmer import NMERReplayBuffer
from lcer.buffers.shuffled import ShuffledHerReplayBuffer
from lcer.termination import termination_fn_for
from lcer.training import resume, train

__all__ = [
    "LCERReplayBuffer",
    "NMERReplayBuffer",
    "ShuffledHerReplayBuffer",
    "resume",
    "termination_fn_for",
    "train",
]
__version__ = "0.1.0"
