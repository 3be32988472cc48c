"""A defender's typical movement, played at the speed a causal predictor expects of it.

The response layer's second kind (:mod:`nao_duet.interaction.response`, ``kind`` 1). A
template indexed by the *attack's* progress moves when the attacker moves; a person
answers with a timing of their own. Here two things are learned from the training pairs:

* **the path** ``P``: the training defenders' mean posture (in the reactor's posture
  space, whose origin is their mean posture) by the fraction of *their own* movement done
  so far (their path length in the feature space over its total), smoothed and resampled
  by its own length, so that moving along it at a constant rate moves the answer's joints
  at a constant speed;
* **the speed predictor**: ridge regression of the defender's joint speed (each recording
  standardised) on causal features of the attacker's postures (:func:`speed_features`):
  the attack's progress (:data:`PROGRESS_BINS` bins of 1/12 of the median attack), the
  time since the interaction began (:data:`TIME_BINS` bins of :data:`TIME_BIN_FRAMES`
  frames), and the attacker's posture speed, smoothed, at lags 0 to 18 frames.

Live, per frame: ``rate_t = max(s_t + offset, 0)`` with ``s_t`` the predicted speed, the
phase ``phi_t = sum(rate) / total`` (``total``: a high percentile of the training
recordings' sums, so that a typical answer runs the path once), folded back and forth
over ``[0, 1]`` so that a long interaction keeps moving, and the shape ``P(phi_t)``. So
the answer moves when a defender is expected to, at the speed expected, along the way
defenders move. Measured on people never seen, pooled (issue 19,
docs/results-interaction.md): it raised the answer's speed correlation from the progress
template's 0.10 / 0.15 / 0.16 to 0.155 / 0.26 / 0.28 on SBU punching, SBU kicking and
K3HI punching (K3HI kicking: 0.22 -> 0.19), and the answer follows the attack by
0.23-0.33 s there, as a person's does.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from nao_duet.interaction.sequences import delayed, path_length, smooth, steps
from scipy.ndimage import gaussian_filter1d

PROGRESS_BINS = 36
"""Bins of the attack's progress, each 1/:data:`PROGRESS_PER_BIN` of the median attack."""

PROGRESS_PER_BIN = 12.0
"""Bins per median attack (progress 1 = the median attack's total path length)."""

TIME_BINS = 25
"""Bins of the time since the interaction began."""

TIME_BIN_FRAMES = 3
"""Frames per time bin."""

SPEED_LAGS = (0, 3, 6, 9, 12, 15, 18)
"""Lags [frames] of the attacker's smoothed posture speed among the features."""

SPEED_EMA = 0.4
"""Weight of the new value in the moving average of the attacker's posture speed."""

FEATURES = PROGRESS_BINS + TIME_BINS + len(SPEED_LAGS) + 1
"""Speed-predictor inputs: progress bins, time bins, lagged speeds, a constant."""

RIDGE = 100.0
"""Ridge penalty of the speed predictor (speed columns standardised)."""

OFFSET = 1.5
"""Added to the predicted (standardised) speed before it drives the phase."""

TOTAL_PERCENTILE = 90.0
"""Percentile of the training recordings' summed rates that runs the path once."""

PATH_POINTS = 40
"""Points of the resampled path."""

PATH_BINS = 40
"""Bins of the defenders' own movement fraction when the path is averaged."""

PATH_SMOOTHING = 2.0
"""Gaussian smoothing of the averaged path, in bins."""

_FINE = 400


def speed_features(actor_postures: np.ndarray, scale: float) -> np.ndarray:
    """Causal speed-predictor inputs (T, :data:`FEATURES`) of one actor posture sequence.

    Args:
        actor_postures: The actor's postures (T, k), posture units.
        scale: One over the training recordings' median path length (posture units^-1).
    """
    z = np.asarray(actor_postures, dtype=np.float64)
    n = len(z)
    progress = path_length(z) * scale
    out = np.zeros((n, FEATURES))
    rows = np.arange(n)
    out[rows, np.minimum((progress * PROGRESS_PER_BIN).astype(int), PROGRESS_BINS - 1)] = 1.0
    out[rows, PROGRESS_BINS + np.minimum(rows // TIME_BIN_FRAMES, TIME_BINS - 1)] = 1.0
    smoothed = smooth(steps(z), 1.0 - SPEED_EMA)
    first = PROGRESS_BINS + TIME_BINS
    for j, lag in enumerate(SPEED_LAGS):
        out[:, first + j] = delayed(smoothed, lag)
    out[:, -1] = 1.0
    return out


def feature_speed(postures: np.ndarray, components: np.ndarray, joints: int) -> np.ndarray:
    """Speed (T - 1,) of a posture sequence (T, dim) in its feature space.

    ``components`` (dim, D) back-projects postures to features. With ``joints`` > 0 the
    features are that many joints' 3-D positions and the speed is their mean norm (the
    evaluation's joint speed, up to a constant); otherwise the features' Euclidean norm.
    """
    step = np.diff(np.asarray(postures, dtype=np.float64), axis=0) @ components
    if joints:
        return np.linalg.norm(step.reshape(len(step), joints, 3), axis=-1).mean(axis=1)
    return np.linalg.norm(step, axis=1)


def fit_speed_predictor(
    actor_postures: Sequence[np.ndarray], reactor_speeds: Sequence[np.ndarray], scale: float
) -> np.ndarray:
    """Ridge weights (:data:`FEATURES`,) of the standardised defender speed.

    The features of frame t predict the speed from frame t - 1 to t (``reactor_speeds``:
    per recording (T - 1,)). Speed columns are standardised for the penalty, and the
    weights returned apply to the raw :func:`speed_features`.
    """
    x = np.concatenate([speed_features(z, scale)[1:] for z in actor_postures])
    y = np.concatenate([(s - s.mean()) / (s.std() + 1e-9) for s in reactor_speeds])
    first = PROGRESS_BINS + TIME_BINS
    centre, spread = np.zeros(FEATURES), np.ones(FEATURES)
    centre[first:-1] = x[:, first:-1].mean(axis=0)
    spread[first:-1] = np.maximum(x[:, first:-1].std(axis=0), 1e-9)
    xs = (x - centre) / spread
    w = np.linalg.solve(xs.T @ xs + RIDGE * np.eye(FEATURES), xs.T @ y)
    raw = w / spread
    raw[-1] -= float(centre @ raw)
    return raw


def rates(actor_postures: np.ndarray, scale: float, weights: np.ndarray) -> np.ndarray:
    """Phase rate per frame (T,): ``max(predicted speed + OFFSET, 0)``."""
    return np.maximum(speed_features(actor_postures, scale) @ weights + OFFSET, 0.0)


def phase_total(actor_postures: Sequence[np.ndarray], scale: float, weights: np.ndarray) -> float:
    """The summed rate that runs the path once (:data:`TOTAL_PERCENTILE` of the recordings)."""
    sums = [float(rates(z, scale, weights).sum()) for z in actor_postures]
    total = float(np.percentile(sums, TOTAL_PERCENTILE)) if sums else 0.0
    return total if total > 1e-12 else 1.0


def folded(phase: np.ndarray) -> np.ndarray:
    """A phase folded back and forth over [0, 1] (0 -> 1 -> 0 -> ...)."""
    return 1.0 - np.abs(1.0 - np.mod(phase, 2.0))


def fit_path(
    reactor_postures: Sequence[np.ndarray],
    components: np.ndarray,
    joints: int,
) -> np.ndarray:
    """The defenders' mean posture by their own movement fraction (:data:`PATH_POINTS`, dim),
    resampled by its length in the feature space (as :func:`feature_speed` measures it).
    Where no defender moves, the path stays at the posture space's origin (their mean
    posture): the layer then adds nothing.
    """
    dim = reactor_postures[0].shape[1]
    total, count = np.zeros((PATH_BINS, dim)), np.zeros(PATH_BINS)
    for r in reactor_postures:
        moved = np.concatenate([[0.0], np.cumsum(feature_speed(r, components, joints))])
        if moved[-1] <= 1e-12:
            continue
        index = np.clip(np.rint(moved / moved[-1] * (PATH_BINS - 1)).astype(int), 0, PATH_BINS - 1)
        np.add.at(total, index, r)
        np.add.at(count, index, 1.0)
    filled = np.flatnonzero(count)
    if filled.size == 0:
        return np.zeros((PATH_POINTS, dim))
    nearest = filled[np.abs(np.arange(PATH_BINS)[:, None] - filled[None, :]).argmin(axis=1)]
    path = gaussian_filter1d(total[nearest] / count[nearest][:, None], PATH_SMOOTHING, axis=0)
    fine_at = np.linspace(0.0, PATH_BINS - 1.0, _FINE)
    fine = np.stack([np.interp(fine_at, np.arange(PATH_BINS), path[:, j]) for j in range(dim)], 1)
    length = np.concatenate([[0.0], np.cumsum(feature_speed(fine, components, joints))])
    if length[-1] <= 1e-12:  # the defenders' moves average out to standing
        return np.repeat(fine[:1], PATH_POINTS, axis=0)
    even = np.linspace(0.0, length[-1], PATH_POINTS)
    return np.stack([np.interp(even, length, fine[:, j]) for j in range(dim)], axis=1)


def path_at(path: np.ndarray, position: np.ndarray) -> np.ndarray:
    """The path (K, dim) at folded phases (T,) in [0, 1] -> (T, dim), linear between points."""
    points = path.shape[0]
    at = np.clip(np.asarray(position, dtype=np.float64) * (points - 1), 0.0, points - 1.0)
    low = np.floor(at).astype(int)
    high = np.minimum(low + 1, points - 1)
    frac = (at - low)[:, None]
    return path[low] * (1.0 - frac) + path[high] * frac


class SpeedFeatureState:
    """:func:`speed_features` and the phase, one actor posture at a time."""

    def __init__(self, scale: float, weights: np.ndarray, total: float) -> None:
        self._scale = scale
        self._w = np.asarray(weights, dtype=np.float64)
        self._total = total
        self._first = PROGRESS_BINS + TIME_BINS
        self._ring = max(SPEED_LAGS) + 1  # the lagged values still read
        self.reset()

    def reset(self) -> None:
        """Back to the interaction's start."""
        self._last: np.ndarray | None = None
        self._travel = 0.0
        self._smoothed = 0.0
        self._history = [0.0] * self._ring
        self._frame = 0
        self._phase = 0.0

    def step(self, actor_posture: np.ndarray) -> float:
        """This frame's actor posture (k,) -> the folded phase in [0, 1]."""
        step = 0.0
        if self._last is not None:
            d = actor_posture - self._last
            step = float(np.sqrt(d @ d))
        self._last = np.array(actor_posture, dtype=np.float64)
        self._travel += step
        t = self._frame
        past = 1.0 - SPEED_EMA  # as sequences.smooth weighs it
        self._smoothed = step if t == 0 else past * self._smoothed + (1.0 - past) * step
        self._history[t % self._ring] = self._smoothed
        w = self._w
        progress = min(int(self._travel * self._scale * PROGRESS_PER_BIN), PROGRESS_BINS - 1)
        speed = w[progress] + w[PROGRESS_BINS + min(t // TIME_BIN_FRAMES, TIME_BINS - 1)]
        for j, lag in enumerate(SPEED_LAGS):
            speed += w[self._first + j] * self._history[max(t - lag, 0) % self._ring]
        speed += w[-1]
        self._phase += max(speed + OFFSET, 0.0) / self._total
        self._frame += 1
        return float(1.0 - abs(1.0 - self._phase % 2.0))
