"""The statistics of the thesis' tables and figures: mean and IQR over seeds, EMA smoothing."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

SMOOTHING = 0.75  # the thesis' exponential smoothing factor of its learning-curve figures


def whole(value: float) -> str:
    """A table's whole number: ``-`` for NaN (no value yet), and ``0``, not ``-0``, for a
    value that rounds to zero from below (a mean of −0.4 over seeds is no negative cell)."""
    if value != value:
        return "-"
    text = f"{value:.0f}"
    return "0" if text == "-0" else text


def mean_iqr(values: Sequence[float]) -> tuple[float, float]:
    """Mean and interquartile range (q75 - q25, linear interpolation) of ``values``."""
    data = np.asarray(values, dtype=float)
    if data.size == 0:
        return float("nan"), float("nan")
    q25, q75 = np.percentile(data, [25, 75])
    return float(data.mean()), float(q75 - q25)


def ema(values: Sequence[float] | np.ndarray, weight: float = SMOOTHING) -> np.ndarray:
    """Exponential moving average as TensorBoard smooths: s_0 = x_0,
    s_t = weight * s_(t-1) + (1 - weight) * x_t."""
    if not 0 <= weight < 1:
        raise ValueError(f"smoothing weight must lie in [0, 1), got {weight}")
    data = np.asarray(values, dtype=float)
    out = np.empty_like(data)
    for t, x in enumerate(data):  # a curve has tens of points; clarity over vectorization
        out[t] = x if t == 0 else weight * out[t - 1] + (1 - weight) * x
    return out


def band(
    curves: Sequence[Sequence[float] | np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step mean, q25 and q75 over seeds of equally long curves."""
    data = np.asarray(curves, dtype=float)
    q25, q75 = np.percentile(data, [25, 75], axis=0)
    return data.mean(axis=0), q25, q75
