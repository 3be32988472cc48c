"""The answer's movement: keep a learned answer moving as a person's would, and in time.

On people it has not seen, a mapping trained for the least posture error answers with
little movement (about half of a person's on SBU and K3HI, issue 19): what differs from
one person's answer to the next averages away. :class:`ResponseLayer` runs after the
mapping, in the reactor's posture space (that space's units), one frame at a time::

    y_t = ema(gain * f_t + template_gain * T(p_t))

* ``f_t``: the mapping's answer. The posture space's origin is the training reactors'
  mean posture, so ``gain`` scales the answer's deviation from it.
* ``ema``: an exponential moving average (weight ``alpha`` on the past per frame; 0 = no
  smoothing). The window map passes the tracker's jitter on, and the template's slope
  changes at its bin centres; smoothed, the answer's speed follows the person's more
  closely (measured with a 0.1 s time constant and 12 bins, speed correlation pooled over
  held-out people: SBU punching 0.12 -> 0.17, kicking 0.07 -> 0.18, K3HI punching 0.10
  -> 0.21), at no cost in posture error.
* ``p_t``: the attack's progress, the actor's path length in its posture space since the
  interaction began (the sum of ``|z_t - z_{t-1}|``), times ``progress_scale`` (one over
  the median total of the training recordings): 0 before the actor moves, about 1 when a
  typical attack is over. Causal, one subtraction and a norm per frame.
* ``T``: the training reactors' mean residual (recorded posture minus the smoothed
  answer) by progress, in ``bins`` bins over ``[0, top]``, linear between bin centres and
  held beyond the end ones: the part of the answer timed by the attack that the window
  map averages away.

``kind`` 1 (:mod:`nao_duet.interaction.timed_path`) swaps ``T(p_t)`` for the training
defenders' typical path ``P(phi_t)``, played at the speed a causal predictor expects of
a defender (``phi_t``: the phase that speed drives): the answer moves when and as fast
as a defender is expected to, rather than in step with the attacker.

:func:`choose` picks the kind, ``gain``, ``template_gain`` and the smoothing (none or the
configured one, applied whenever the layer changes the answer) on participants held out
of training. Movement and posture error pull
against each other there: a moving answer pays error unless it is well timed. So the
choice stays within an error budget, ``(1 + error_budget)`` times the least error any
choice makes; within it, the least error among the choices whose answer moves at least
``min_amplitude`` as much as the recorded reactors (RMS deviation from each recording's
own mean, pooled over the recordings), or, when none does, the one that moves most. An
answer that already moves enough and is within the budget is kept as it is (gain 1, no
template, no smoothing): on a handful of validation recordings the least error is partly
chance, and a net that answers well (clean data) has nothing to gain from the layer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from nao_duet.interaction import timed_path
from nao_duet.interaction.exceptions import InteractionError
from nao_duet.interaction.sequences import delayed, path_length, smooth

__all__ = [  # delayed, path_length and smooth are the layer's time operations, kept here too
    "Choice",
    "ResponseLayer",
    "ResponseState",
    "alpha_for",
    "choose",
    "delayed",
    "fit_template",
    "fit_timed",
    "path_length",
    "progress_scale",
    "smooth",
]

PROGRESS_BINS = 12
"""Bins of the progress template over ``[0, PROGRESS_TOP]``."""

PROGRESS_TOP = 1.5
"""Progress range of the template (1 = the median attack's total path length)."""

GAINS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)
"""Gains on the mapping's answer tried by :func:`choose`."""

TEMPLATE_GAINS = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
"""Gains on the progress template tried by :func:`choose`."""

PARAMS = (
    "gain",
    "template_gain",
    "alpha",
    "progress_scale",
    "top",
    "delay",
    "kind",
    "phase_total",
)
"""The layer's scalars, in the order they are stored (``mapping.response.params``; files
written before ``delay`` hold the first five, read as delay 0; before ``kind``, six, read
as kind 0)."""

PROGRESS_TEMPLATE, TIMED_PATH = 0, 1
"""The layer's kinds: the template by the attack's progress, the timed defender path."""

MAX_DELAY_FRAMES = 120
"""Longest reaction delay of the template [frames] (4 s at 30 Hz)."""


def alpha_for(smoothing_s: float, fps: float) -> float:
    """The moving average's weight on the past per frame for a time constant in s."""
    return float(np.exp(-1.0 / (smoothing_s * fps))) if smoothing_s > 0 else 0.0


@dataclass(frozen=True)
class ResponseLayer:
    """What follows the mapping (see the module docstring).

    Attributes:
        gain: Factor on the mapping's answer (its deviation from the mean posture).
        template_gain: Factor on the progress template.
        alpha: Moving average's weight on the past per frame, in [0, 1).
        progress_scale: One over the training recordings' median path length (posture
            units^-1), > 0.
        template: Mean residual by progress bin, (bins, reactor_dim), posture units.
        top: Progress at the far edge of the last bin, > 0.
        delay: Reaction delay of the template [frames], 0 to :data:`MAX_DELAY_FRAMES`:
            it reads the progress of ``delay`` frames ago, so its movement follows the
            attacker's by that much (as a person's answer does).
        kind: :data:`PROGRESS_TEMPLATE` (``template`` by the attack's progress) or
            :data:`TIMED_PATH` (``template`` is the defenders' path, played at the
            phase ``speed_weights`` and ``phase_total`` drive).
        speed_weights: The timed path's speed predictor (:data:`timed_path.FEATURES`,);
            empty for the progress template.
        phase_total: The summed rate that runs the timed path once, > 0.
    """

    gain: float
    template_gain: float
    alpha: float
    progress_scale: float
    template: np.ndarray = field(repr=False)
    top: float = PROGRESS_TOP
    delay: int = 0
    kind: int = PROGRESS_TEMPLATE
    speed_weights: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    phase_total: float = 1.0

    def __post_init__(self) -> None:
        t = np.array(self.template, dtype=np.float64)
        w = np.array(self.speed_weights, dtype=np.float64).reshape(-1)
        values = (
            self.gain,
            self.template_gain,
            self.alpha,
            self.progress_scale,
            self.top,
            self.phase_total,
        )
        if not (np.all(np.isfinite(values)) and np.all(np.isfinite(t)) and np.all(np.isfinite(w))):
            raise InteractionError("response layer holds NaN or infinite values")
        if self.kind not in (PROGRESS_TEMPLATE, TIMED_PATH):
            raise InteractionError(
                f"response kind must be {PROGRESS_TEMPLATE} (progress template) or"
                f" {TIMED_PATH} (timed path), got {self.kind}"
            )
        wanted = timed_path.FEATURES if self.kind == TIMED_PATH else 0
        if w.size != wanted:
            raise InteractionError(
                f"response speed_weights must hold {wanted} values for kind {self.kind},"
                f" got {w.size}"
            )
        if self.phase_total <= 0:
            raise InteractionError(f"response phase_total must be > 0, got {self.phase_total}")
        if t.ndim != 2 or t.shape[0] < 1:
            raise InteractionError(f"response template must be (bins, dim), got {t.shape}")
        if not 0.0 <= self.alpha < 1.0:
            raise InteractionError(f"response alpha must be in [0, 1), got {self.alpha}")
        if self.progress_scale <= 0 or self.top <= 0:
            raise InteractionError("response progress_scale and top must be > 0")
        if self.delay != int(self.delay) or not 0 <= self.delay <= MAX_DELAY_FRAMES:
            raise InteractionError(
                f"response delay must be a whole number of frames in [0, {MAX_DELAY_FRAMES}],"
                f" got {self.delay}"
            )
        object.__setattr__(self, "delay", int(self.delay))
        object.__setattr__(self, "kind", int(self.kind))
        object.__setattr__(self, "phase_total", float(self.phase_total))
        t.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "template", t)
        object.__setattr__(self, "speed_weights", w)

    @property
    def dim(self) -> int:
        """Reactor posture dimension."""
        return int(self.template.shape[1])

    def template_at(self, progress: np.ndarray) -> np.ndarray:
        """The template at progress values (T,) -> (T, dim) (linear between centres)."""
        bins = self.template.shape[0]
        position = np.clip(np.asarray(progress) / self.top * bins - 0.5, 0.0, bins - 1.0)
        low = np.floor(position).astype(int)
        high = np.minimum(low + 1, bins - 1)
        frac = (position - low)[:, None]
        return self.template[low] * (1.0 - frac) + self.template[high] * frac

    def shape_of(self, actor_postures: np.ndarray) -> np.ndarray:
        """The template's part (T, dim) for one actor posture sequence (T, k), before gain."""
        if self.kind == TIMED_PATH:
            rate = timed_path.rates(actor_postures, self.progress_scale, self.speed_weights)
            phase = timed_path.folded(np.cumsum(rate) / self.phase_total)
            return timed_path.path_at(self.template, phase)
        progress = delayed(path_length(actor_postures) * self.progress_scale, self.delay)
        return self.template_at(progress)

    def apply(self, answers: np.ndarray, actor_postures: np.ndarray) -> np.ndarray:
        """One sequence's mapping answers (T, dim) and actor postures (T, k) -> (T, dim)."""
        out = self.gain * np.asarray(answers, dtype=np.float64)
        if self.template_gain:
            out = out + self.template_gain * self.shape_of(actor_postures)
        return smooth(out, self.alpha)

    def state(self) -> ResponseState:
        """A fresh live state."""
        return ResponseState(self)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{"params": (8,), "template": (bins, dim)}`` (see :data:`PARAMS`), and
        ``"speed_weights"`` for the timed path."""
        params = np.array([getattr(self, name) for name in PARAMS], dtype=np.float64)
        out = {"params": params, "template": np.array(self.template)}
        if self.kind == TIMED_PATH:
            out["speed_weights"] = np.array(self.speed_weights)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ResponseLayer:
        """Inverse of :meth:`to_arrays`.

        Raises:
            InteractionError: Missing or malformed arrays.
        """
        if set(arrays) not in ({"params", "template"}, {"params", "template", "speed_weights"}):
            raise InteractionError(
                "response layer needs arrays params and template (and speed_weights for"
                f" the timed path), got {sorted(arrays)}"
            )
        params = np.asarray(arrays["params"], dtype=np.float64)
        if params.shape not in ((len(PARAMS),), (6,), (5,)):
            raise InteractionError(
                f"response params must be {len(PARAMS)} values ({', '.join(PARAMS)}),"
                f" got shape {params.shape}"
            )
        values = dict(zip(PARAMS, (float(v) for v in params), strict=False))
        whole = {}
        for name in ("delay", "kind"):
            value = values.pop(name, 0.0)
            if value != round(value):
                raise InteractionError(f"response {name} must be a whole number, got {value}")
            whole[name] = int(value)
        weights = arrays.get("speed_weights", np.zeros(0))
        return cls(template=arrays["template"], speed_weights=weights, **whole, **values)

    def describe(self) -> dict[str, Any]:
        """JSON-safe summary (for the model's metadata)."""
        return {name: float(getattr(self, name)) for name in PARAMS} | {
            "bins": int(self.template.shape[0]),
            "kind_name": "timed_path" if self.kind == TIMED_PATH else "progress_template",
        }


class ResponseState:
    """The live form of a :class:`ResponseLayer`: one answer and actor posture per frame."""

    def __init__(self, layer: ResponseLayer) -> None:
        self._layer = layer
        self._gain = layer.gain
        self._template_gain = layer.template_gain
        self._alpha = layer.alpha
        self._scale = layer.progress_scale
        self._bins = layer.template.shape[0]
        self._per_progress = self._bins / layer.top
        self._template = layer.template
        self._delay = layer.delay
        self._timed = (
            timed_path.SpeedFeatureState(
                layer.progress_scale, layer.speed_weights, layer.phase_total
            )
            if layer.kind == TIMED_PATH
            else None
        )
        self.reset()

    def reset(self) -> None:
        """Forget the interaction: progress back to 0, no smoothed answer."""
        self._last: np.ndarray | None = None
        self._smoothed: np.ndarray | None = None
        self._travel = 0.0
        # The path length of the last delay + 1 frames (a ring; the oldest is read).
        self._travels = [0.0] * (self._delay + 1)
        self._frame = 0
        if self._timed is not None:
            self._timed.reset()

    def step(self, answer: np.ndarray, actor_posture: np.ndarray) -> np.ndarray:
        """This frame's mapping answer (dim,) and actor posture (k,) -> the answer (dim,)."""
        if self._timed is not None:
            return self._step_timed(answer, actor_posture)
        if self._last is not None:
            step = actor_posture - self._last
            self._travel += float(np.sqrt(step @ step))
        self._last = np.array(actor_posture)
        raw = self._gain * answer
        if self._template_gain:
            ring = self._travels
            ring[self._frame % len(ring)] = self._travel
            self._frame += 1
            # delay frames ago (the first frame's 0 before then)
            travel = ring[self._frame % len(ring)] if self._frame > self._delay else 0.0
            position = travel * self._scale * self._per_progress - 0.5
            raw = raw + self._template_gain * self._row_at(position)
        return self._smoothed_answer(raw)

    def _step_timed(self, answer: np.ndarray, actor_posture: np.ndarray) -> np.ndarray:
        phase = self._timed.step(actor_posture)
        raw = self._gain * answer
        if self._template_gain:
            raw = raw + self._template_gain * self._row_at(phase * (self._bins - 1))
        return self._smoothed_answer(raw)

    def _row_at(self, position: float) -> np.ndarray:
        """The template (or path) at a fractional row, clamped to its ends, linear between."""
        position = min(max(position, 0.0), self._bins - 1.0)
        low = int(position)
        high = min(low + 1, self._bins - 1)
        frac = position - low
        return self._template[low] * (1.0 - frac) + self._template[high] * frac

    def _smoothed_answer(self, raw: np.ndarray) -> np.ndarray:
        if self._smoothed is None:
            self._smoothed = raw
        else:
            self._smoothed = self._alpha * self._smoothed + (1.0 - self._alpha) * raw
        return self._smoothed.copy()


def progress_scale(actor_postures: Sequence[np.ndarray]) -> float:
    """One over the median total path length of the recordings' actors (posture units)."""
    totals = [path_length(z)[-1] for z in actor_postures]
    median = float(np.median(totals)) if totals else 0.0
    return 1.0 / median if median > 1e-12 else 1.0


def fit_template(
    actor_postures: Sequence[np.ndarray],
    residuals: Sequence[np.ndarray],
    scale: float,
    bins: int = PROGRESS_BINS,
    top: float = PROGRESS_TOP,
    delay: int = 0,
) -> np.ndarray:
    """Mean residual (bins, dim) by progress bin; an empty bin takes the nearest filled one.

    Args:
        actor_postures: Per recording, the actor's postures (T, k).
        residuals: Per recording, recorded reactor posture minus the answer (T, dim).
        scale: The progress scale (:func:`progress_scale`).
        bins, top: The template's bins over progress ``[0, top]``.
        delay: Each residual is binned by the progress of ``delay`` frames before it.
    """
    dim = residuals[0].shape[1]
    total = np.zeros((bins, dim))
    count = np.zeros(bins)
    for z, r in zip(actor_postures, residuals, strict=True):
        progress = delayed(path_length(z) * scale, delay)
        index = np.minimum((progress / top * bins).astype(int), bins - 1)
        np.add.at(total, index, r)
        np.add.at(count, index, 1.0)
    filled = np.flatnonzero(count)
    if filled.size == 0:
        return total
    nearest = filled[np.abs(np.arange(bins)[:, None] - filled[None, :]).argmin(axis=1)]
    return total[nearest] / count[nearest][:, None]


def fit_timed(
    actor_postures: Sequence[np.ndarray],
    reactor_postures: Sequence[np.ndarray],
    components: np.ndarray,
    joints: int,
    scale: float,
) -> ResponseLayer:
    """A timed-path layer (gain 1, no template gain, no smoothing) fitted on recordings.

    Args:
        actor_postures: Per recording, the actor's postures (T, k).
        reactor_postures: Per recording, the recorded reactor's postures (T, dim).
        components: The reactor space's back-projection (dim, D).
        joints: Joints in the reactor features (see :func:`timed_path.feature_speed`).
        scale: The progress scale (:func:`progress_scale`).
    """
    speeds = [timed_path.feature_speed(r, components, joints) for r in reactor_postures]
    weights = timed_path.fit_speed_predictor(actor_postures, speeds, scale)
    total = timed_path.phase_total(actor_postures, scale, weights)
    path = timed_path.fit_path(reactor_postures, components, joints)
    return ResponseLayer(
        1.0, 0.0, 0.0, scale, path, kind=TIMED_PATH, speed_weights=weights, phase_total=total
    )


@dataclass(frozen=True)
class Choice:
    """What :func:`choose` picked and why."""

    layer: ResponseLayer
    record: dict[str, Any]


def _figures(
    answers: Sequence[np.ndarray], truths: Sequence[np.ndarray], components: np.ndarray
) -> tuple[float, float]:
    """(mean per-frame feature distance, pooled amplitude) of answers in posture space
    against recorded features less the space's mean (``components``: (dim, D))."""
    distance, answer_ss, truth_ss, frames = 0.0, 0.0, 0.0, 0
    for a, ft in zip(answers, truths, strict=True):
        fa = a @ components
        distance += float(np.linalg.norm(fa - ft, axis=1).sum())
        answer_ss += float(np.sum((fa - fa.mean(axis=0)) ** 2))
        truth_ss += float(np.sum((ft - ft.mean(axis=0)) ** 2))
        frames += a.shape[0]
    return distance / frames, float(np.sqrt(answer_ss / truth_ss)) if truth_ss > 0 else 0.0


def choose(
    train: tuple[Sequence[np.ndarray], Sequence[np.ndarray], Sequence[np.ndarray]],
    validation: tuple[Sequence[np.ndarray], Sequence[np.ndarray], Sequence[np.ndarray]],
    components: np.ndarray,
    min_amplitude: float,
    alphas: Sequence[float],
    error_budget: float,
    delays: Sequence[int] = (0,),
    kinds: Sequence[int] = (PROGRESS_TEMPLATE,),
    joints: int = 0,
) -> Choice:
    """Pick the layer's gains and smoothing on held-out recordings.

    Args:
        train: (answers, actor postures, recorded reactor postures) per training
            recording: the template is the mean residual of these answers.
        validation: (answers, actor postures, recorded reactor features less the
            space's mean (T, D)) for recordings of people held out of those answers' fit.
        components: The reactor space's back-projection (dim, D): errors and amplitudes
            are measured on the recorded features, as the evaluation measures skeletons
            (what the posture space cannot hold counts).
        min_amplitude: Least pooled amplitude wanted (0: the least-error answer).
        alphas: Moving-average weights tried.
        error_budget: Relative error above the least any choice makes that a choice
            may cost for its movement (0.05: 5 %).
        delays: The template's reaction delays tried [frames] (see
            :class:`ResponseLayer`), chosen with the gains and the smoothing.
        kinds: The layer kinds tried (:data:`PROGRESS_TEMPLATE`, :data:`TIMED_PATH`).
        joints: For the timed path: the reactor features are that many joints' 3-D
            positions (0: other features; see :func:`timed_path.feature_speed`).

    Returns:
        The layer (template fitted on ``train``) and the validation record.
    """
    answers, actors, truths = train
    scale = progress_scale(actors)
    v_answers, v_actors, v_truths = validation
    v_paths = [path_length(z) * scale for z in v_actors]
    rows: list[tuple[dict[str, Any], ResponseLayer]] = []
    shapes: list[tuple[int, int, float, ResponseLayer, list[np.ndarray]]] = []
    unknown = sorted(set(kinds) - {PROGRESS_TEMPLATE, TIMED_PATH})
    if unknown:
        raise InteractionError(f"response choice: unknown kinds {unknown}")
    tried = [(d, a) for d in delays for a in alphas] if PROGRESS_TEMPLATE in kinds else []
    for delay, alpha in tried:
        v_progress = [delayed(p, delay) for p in v_paths]
        smoothed = [smooth(a, alpha) for a in answers]
        template = fit_template(
            actors, [t - s for t, s in zip(truths, smoothed, strict=True)], scale, delay=delay
        )
        layer = ResponseLayer(1.0, 0.0, alpha, scale, template, delay=delay)
        # The moving average is linear: smooth each part once.
        shapes.append(
            (
                PROGRESS_TEMPLATE,
                delay,
                alpha,
                layer,
                [smooth(layer.template_at(p), alpha) for p in v_progress],
            )
        )
    if TIMED_PATH in kinds:
        timed = fit_timed(actors, truths, components, joints, scale)
        for alpha in alphas:
            layer = replace(timed, alpha=alpha)
            shapes.append(
                (TIMED_PATH, 0, alpha, layer, [smooth(layer.shape_of(z), alpha) for z in v_actors])
            )
    for kind, delay, alpha, base, v_shapes in shapes:
        v_smoothed = [smooth(a, alpha) for a in v_answers]
        for gain in GAINS:
            for template_gain in TEMPLATE_GAINS:
                outputs = [
                    gain * s + template_gain * shape
                    for s, shape in zip(v_smoothed, v_shapes, strict=True)
                ]
                error, amplitude = _figures(outputs, v_truths, components)
                row = {
                    "kind": kind,
                    "delay": delay,
                    "alpha": alpha,
                    "gain": gain,
                    "template_gain": template_gain,
                    "error": error,
                    "amplitude": amplitude,
                }
                rows.append((row, replace(base, gain=gain, template_gain=template_gain)))
    if not rows:
        raise InteractionError("response choice needs at least one smoothing to try")
    # The answer as it is (no smoothing either), for the rule below.
    identity = replace(rows[0][1], gain=1.0, template_gain=0.0, alpha=0.0)
    error, amplitude = _figures(list(v_answers), v_truths, components)
    row = {
        "kind": identity.kind,
        "delay": identity.delay,
        "alpha": 0.0,
        "gain": 1.0,
        "template_gain": 0.0,
        "error": error,
    }
    rows.append((row | {"amplitude": amplitude}, identity))
    least = min(rows, key=lambda r: r[0]["error"])[0]
    within = [r for r in rows if r[0]["error"] <= (1.0 + error_budget) * least["error"]]
    enough = [r for r in within if r[0]["amplitude"] >= min_amplitude]
    plain = [r for r in enough if (r[0]["gain"], r[0]["template_gain"], r[0]["alpha"]) == (1, 0, 0)]
    if plain:  # the answer as it is moves enough and is within the budget: kept
        row, layer = plain[0]
    elif enough:  # moves enough: the least error of those
        row, layer = min(enough, key=lambda r: (r[0]["error"], -r[0]["amplitude"]))
    else:  # the budget does not allow enough: the most movement it allows
        row, layer = max(within, key=lambda r: (r[0]["amplitude"], -r[0]["error"]))
    return Choice(
        layer,
        {
            "chosen": row,
            "least_error": least,
            "min_amplitude": min_amplitude,
            "error_budget": error_budget,
            "validation_recordings": len(v_answers),
        },
    )
