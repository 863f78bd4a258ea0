"""The one interpolation step shared by LCER-RM, LCER-CC and NMER (pure functions)."""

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

    The next state is ``s' = s + delta`` with the state delta ``delta = s' - s`` interpolated
    by the same ``lam``, as in the thesis' code. Since ``lam`` is shared, ``s + delta`` equals
    ``s'_a + lam * (s'_b - s'_a)``, which is how it is computed: fewer passes, and a row mixed
    with itself comes back bit for bit.
    """
    lam = np.asarray(lam, dtype=np.float32).reshape(-1, 1)

    def lerp(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out = np.subtract(y, x)
        out *= lam if out.ndim == 2 else lam[:, 0]
        out += x
        return out

    return Transitions(
        lerp(a.observations, b.observations),
        lerp(a.actions, b.actions),
        lerp(a.rewards, b.rewards),
        lerp(a.next_observations, b.next_observations),
    )


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """N(0, 1) samples in float32 by the Box-Muller transform.

    About 2.5x faster than ``Generator.standard_normal`` for LCER-CC's per-component noise
    (``benchmarks/sampling_cost.py`` prints both); float32 uniforms bound ``|z|`` by 5.8.
    """
    n = int(np.prod(shape))
    half = (n + 1) // 2
    u = rng.random((2, half), dtype=np.float32)
    radius = np.sqrt(np.float32(-2.0) * np.log1p(-u[0]))
    angle = np.float32(2.0 * np.pi) * u[1]
    out = np.empty(2 * half, dtype=np.float32)
    np.multiply(radius, np.cos(angle), out=out[:half])
    np.multiply(radius, np.sin(angle), out=out[half:])
    return out[:n].reshape(shape)
