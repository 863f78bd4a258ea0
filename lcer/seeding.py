"""The two seeding rules every lcer component shares."""

from __future__ import annotations

import numpy as np

SEED_BOUND = 2**31 - 1  # seeds stay valid for every library (scikit-learn, faiss, SB3)


def buffer_seed(seed: int | None) -> int:
    """The seed of a buffer's own generator: ``seed``, or one drawn from numpy's global
    state, which SB3's ``seed=`` has seeded before it builds the buffer."""
    return int(np.random.randint(SEED_BOUND)) if seed is None else int(seed)  # noqa: NPY002


def child_seed(rng: np.random.Generator) -> int:
    """A seed for a library call (k-means++, faiss, scikit-learn) drawn from ``rng``."""
    return int(rng.integers(SEED_BOUND))
