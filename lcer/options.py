"""The values of the settings that pick one of a few behaviours.

They live here, not beside the buffers and wrappers that act on them, because those modules
import Stable-Baselines3 and PyTorch: the run configuration and the command line check a
setting against these tuples without loading either (``lcer --help`` starts in well under a
second).
"""

from __future__ import annotations

# ``insert``: when a transition becomes sampleable (lcer.buffers.episodic)
INSERT_MODES = ("step", "episode")

# ``nonfinite``: what a buffer does with a NaN or inf transition (lcer.buffers.finite)
NONFINITE_POLICIES = ("raise", "skip")

# ``per_refresh``: when a PER agent writes |δ| back (lcer.agents.per_sbx): after each
# training call (SBX's way) or each gradient step (the thesis'; the PER agents' default)
PRIORITY_REFRESH = ("call", "step")

# ``goal_statistics``: one running mean/std for both goals or one per key (lcer.normalization)
GOAL_STATISTICS = ("shared", "per-key")

__all__ = ["GOAL_STATISTICS", "INSERT_MODES", "NONFINITE_POLICIES", "PRIORITY_REFRESH"]
