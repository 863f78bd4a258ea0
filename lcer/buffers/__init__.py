"""SB3-compatible replay buffers that train on mixup-interpolated transitions."""

from lcer.buffers.base import MixupReplayBuffer
from lcer.buffers.lcer import LCERReplayBuffer
from lcer.buffers.nmer import NMERReplayBuffer

__all__ = ["LCERReplayBuffer", "MixupReplayBuffer", "NMERReplayBuffer"]
