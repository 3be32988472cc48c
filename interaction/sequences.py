"""Causal operations along time on posture sequences (T, k): one row per frame.

Shared by the response layer's kinds (:mod:`nao_duet.interaction.response`,
:mod:`nao_duet.interaction.timed_path`): each value of frame t depends on frames up to t
only, as live.
"""

from __future__ import annotations

import numpy as np


def steps(postures: np.ndarray) -> np.ndarray:
    """Distance moved into each frame (T,), posture units: 0 at the first frame."""
    z = np.asarray(postures, dtype=np.float64)
    return np.concatenate([[0.0], np.linalg.norm(np.diff(z, axis=0), axis=1)])


def path_length(postures: np.ndarray) -> np.ndarray:
    """Cumulative path length (T,) of a posture sequence (T, k): 0 at the first frame."""
    return np.cumsum(steps(postures))


def delayed(values: np.ndarray, frames: int) -> np.ndarray:
    """``values`` ``frames`` steps late along time (the first value held before)."""
    if frames <= 0:
        return np.asarray(values)
    values = np.asarray(values)
    index = np.maximum(np.arange(len(values)) - frames, 0)
    return values[index]


def smooth(values: np.ndarray, alpha: float) -> np.ndarray:
    """Exponential moving average along time, starting at the first value (T, ...):
    ``out[t] = alpha * out[t - 1] + (1 - alpha) * values[t]``."""
    out = np.array(values, dtype=np.float64)
    for t in range(1, out.shape[0]):
        out[t] = alpha * out[t - 1] + (1.0 - alpha) * out[t]
    return out
