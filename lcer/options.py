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

# LCER's clustering (lcer.clustering, lcer.buffers.lcer); the first of each is ours, the
# default, and the thesis' code is scikit-learn's k-means (``kmeans_backend``, LCER-RM) and
# ``MiniBatchKMeans.partial_fit`` asked for each sample's label (LCER-CC)
KMEANS_BACKENDS = ("lloyd", "faiss", "sklearn")
MINIBATCH_BACKENDS = ("sculley", "sklearn")
LABEL_MODES = ("stored", "predict")

__all__ = [
    "GOAL_STATISTICS",
    "INSERT_MODES",
    "KMEANS_BACKENDS",
    "LABEL_MODES",
    "MINIBATCH_BACKENDS",
    "NONFINITE_POLICIES",
    "PRIORITY_REFRESH",
]
