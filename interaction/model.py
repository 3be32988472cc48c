"""The interaction model: two posture spaces, their feature encoders and the mapping.

:func:`fit_interaction_model` learns one from recordings: encode each person's skeletons
into features, fit a PCA posture space per person, window the actor's postures, scale
to [-1, 1] and train the mapping net (trainlm for the FNN, trainbr for the Elman net, or
Adam for the baseline comparison). By default the net is then blended with the ridge map
on the same window, its share chosen on participants held out of training (see
``ModelConfig.shortcut``): on people a small net has not seen, it falls back towards the
linear map instead of below it.

Model files are a pair, ``MODEL.json`` + ``MODEL.safetensors`` (``MODEL`` given without
a suffix, or with either suffix). The JSON holds the format name and version, the
configuration, the feature encoders' descriptions and the metadata (joint layout, frame
rate, window, training recordings, library versions, training record); the safetensors
file holds every array (posture spaces, scalings, net weights), and the JSON records its
SHA-256 so a mismatched or damaged pair is caught. No pickle anywhere. :func:`load_model`
rejects a newer format version, a missing or malformed key, or a damaged array file,
naming what is wrong.

The reactor's encoder is generic: anything with ``kind``, ``dim``, ``encode``,
``decode`` and ``to_json`` works (a NAO joint-angle encoder, for one), and
:func:`register_feature_kind` tells :func:`load_model` how to rebuild it.
"""

from __future__ import annotations

import hashlib
import json
import math
import pathlib
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
import safetensors
import safetensors.numpy
import torch
from nao_duet.interaction.augment import mirrored
from nao_duet.interaction.datasets import Recording
from nao_duet.interaction.exceptions import InteractionError
from nao_duet.interaction.features import (
    FEATURE_KINDS,
    PostureFeatures,
    features_from_json,
    make_features,
)
from nao_duet.interaction.layouts import HUMAN_JOINTS
from nao_duet.interaction.mapping import Mapping
from nao_duet.interaction.nets import (
    MinMaxScaling,
    SequenceObjective,
    build_net,
    net_arrays,
    set_flat_weights,
)
from nao_duet.interaction.place import PLACE_DIM, ReactorPlace
from nao_duet.interaction.posture import PostureSpace
from nao_duet.interaction.response import (
    PROGRESS_TEMPLATE,
    TIMED_PATH,
    ResponseLayer,
    alpha_for,
    choose,
    fit_template,
    fit_timed,
)
from nao_duet.interaction.response import progress_scale as _progress_scale
from nao_duet.interaction.response import smooth as _smooth
from nao_duet.interaction.ridge import RidgeMap
from nao_duet.interaction.train_adam import AdamConfig, train_adam
from nao_duet.interaction.train_br import BrConfig, train_br
from nao_duet.interaction.train_lm import EpochRecord, LmConfig, TrainResult, train_lm
from nao_duet.interaction.windows import history_windows

FORMAT_NAME = "nao-duet-interaction-model"
FORMAT_VERSION = 4
"""Version of the model file layout; :func:`load_model` refuses anything newer (2 added
the response layer, ``mapping.response.*``: a version-1 reader would drop it unseen; 3
its reaction delay, a sixth ``mapping.response.params`` value; 4 its kind and the timed
path's phase total, eight params, and ``mapping.response.speed_weights``)."""

SHORTCUTS = ("blend", "ridge", "none")
"""How the mapping net is combined with the linear (ridge) map: a blend chosen on held-out
people, a residual on top of it, or not at all (the paper's plain net)."""

RIDGE_PENALTIES = ("grouped", "gcv")
"""How the linear map's ridge penalty is chosen: leaving people out, or single frames (GCV)."""

VALIDATION_SPLITS = ("participants", "recordings")
"""What the validation split holds out: whole participants, or whole recordings."""

POSITION_JOINTS = 14
"""Joints in the position features (:class:`~nao_duet.interaction.features.PositionFeatures`:
the 14 non-torso joints, 3 values each)."""

RESPONSE_KINDS = ("progress", "timed", "either")
"""The response layer's kinds the choice may take: the attack-progress template, the timed
defender path (:mod:`nao_duet.interaction.timed_path`), or whichever the validation part
prefers."""

REACTION_DELAY_STEP: float = 0.1
"""Step [s] of the reaction delays the response layer's choice tries (``reaction_delay``)."""

BLEND_VAL_FRACTION: float = 0.15
"""Least share of the recordings a trainbr blend holds out to choose its net's share
(trainbr itself never stops on them, so ``val_fraction`` 0 would leave the share 1)."""

BLEND_GRID = tuple(float(v) for v in np.round(np.linspace(0.0, 1.0, 21), 10))
"""Net shares tried for the ``blend`` shortcut (the linear map gets the rest)."""

TRAINERS = ("lm", "br", "adam")
"""Trainers: ``lm`` (trainlm), ``br`` (trainbr), ``adam``."""

DEFAULT_HISTORY = {"fnn": {"kicking": 5, "default": 10}, "rnn": {"default": 2}}
"""Previous postures in the input window: the paper's 10 (punches) / 5 (kicks) for the
FNN, current plus 2 previous for the Elman net."""


RNN_LINEAR_HISTORY = 15
"""Previous postures in the window of the Elman net's linear part (0.5 s at 30 Hz, about
a strike): the net keeps a memory of the attack, and its linear part keeps one too. With
the FNN's window (5 for kicks) the block's height was lost while it came down after the
kick: unseen kick heights were answered at 0.13 of the response's amplitude (median of
3 seeds), with 15 at 0.09."""


MAX_HISTORY = 300
"""Largest window (``history``, ``linear_history``) in previous postures: 10 s at 30 Hz.
Window memory and the trainers' Jacobians grow with it (100000 took 19 GB)."""

MAX_SEED = 2**64 - 1
"""Largest ``seed`` (torch's limit; numpy takes any non-negative integer)."""

_INT_FIELDS = ("hidden", "seed")
_OPTIONAL_INT_FIELDS = (
    "history",
    "linear_history",
    "actor_components",
    "reactor_components",
    "epochs",
)
_REAL_FIELDS = (
    "variance",
    "fps",
    "val_fraction",
    "time_limit",
    "learning_rate",
    "weight_decay",
    "min_amplitude",
    "smoothing",
    "error_budget",
    "reaction_delay",
)
_BOOL_FIELDS = ("actor_place", "mirror")


def _is_int(value: object) -> bool:
    # bool is an int subclass: True would pass as 1 (fps=true in a JSON loads as 1 Hz).
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return _is_int(value) or isinstance(value, (float, np.floating))


class ModelFileError(InteractionError):
    """A model file pair that is missing, damaged, from a newer version or inconsistent."""


def default_history(net: str, interaction: str | None) -> int:
    """The paper's window length for this net and interaction."""
    table = DEFAULT_HISTORY[net]
    return table.get(interaction or "", table["default"])


PAPER_COMPONENTS: tuple[int, int] = (2, 4)
"""Axes of the paper's posture spaces: 2 to 4 (Vogt et al. 2014)."""


BR_WORK_BUDGET: float = 3e11
"""Work of one default trainbr run, in error elements times weights squared (the cost of
forming ``JᵀJ`` once is N_e N_w²): a deterministic epoch limit for models whose
``epochs`` is None, so that the default train costs about 20-30 s of CPU on the shared
data whatever its size, without leaning on the time limit (:func:`br_epoch_budget`)."""

BR_EPOCHS_RANGE: tuple[int, int] = (10, 1000)
"""Fewest and most epochs the budget gives (1000: MATLAB's trainbr default)."""


def br_epoch_budget(n_errors: int, n_weights: int) -> int:
    """trainbr's epoch limit for a problem of ``n_errors`` error elements and
    ``n_weights`` weights when none is given: :data:`BR_WORK_BUDGET` over the work of
    one epoch, within :data:`BR_EPOCHS_RANGE`. E.g. the default Elman net on the shared
    data's kicking (33-10-12, 572 weights, about 80,000 error elements with the mirrored
    copies) gets 12 epochs per run (measured); a 12-10-4 net (274 weights) on SBU
    kicking alone, about 380. The paper's preset (:func:`paper_config`) keeps MATLAB's 1000."""
    low, high = BR_EPOCHS_RANGE
    per_epoch = float(n_errors) * float(n_weights) ** 2
    return int(min(high, max(low, BR_WORK_BUDGET // max(per_epoch, 1.0))))


def paper_config(net: str, components: int = 4, **overrides: Any) -> ModelConfig:
    """The paper's model, straight: what ``nao-duet train --paper`` trains.

    Posture spaces of ``components`` axes (2-4) for both people, no mirrored copies, no
    linear map beside the net (shortcut ``none``), no response layer, the paper's window
    (FNN: 10 previous postures for punches, 5 for kicks; Elman: 2) and trainer (FNN:
    trainlm with early stopping; Elman: trainbr), 10 tanh units, MATLAB's epoch limits.

    Args:
        net: ``"fnn"`` or ``"rnn"``.
        components: Axes of both posture spaces, 2 to 4.
        overrides: Other :class:`ModelConfig` fields that do not change the model
            (``seed``, ``time_limit``, ``fps``, ``val_fraction``, ``validation``,
            feature kinds).

    Raises:
        InteractionError: ``components`` outside 2-4, or an override that would make it
            another model than the paper's.
    """
    low, high = PAPER_COMPONENTS
    if not low <= components <= high:
        raise InteractionError(
            f"the paper's posture spaces have {low} to {high} axes, got {components}"
        )
    fixed = {"shortcut", "mirror", "actor_place", "trainer", "history", "hidden", "epochs"}
    fixed |= {"actor_components", "reactor_components", "linear_history", "variance"}
    fixed |= {"min_amplitude", "smoothing", "error_budget", "reaction_delay", "response_kind"}
    changed = sorted(fixed & set(overrides))
    if changed:
        raise InteractionError(
            f"the paper's model fixes {', '.join(changed)}; leave them out of the preset"
        )
    return ModelConfig(
        net=net,
        epochs=1000,  # MATLAB's trainlm and trainbr default, not the work budget
        actor_components=components,
        reactor_components=components,
        shortcut="none",
        mirror=False,
        min_amplitude=0.0,
        smoothing=0.0,
        **overrides,
    )


GRAM_PRECISION: str = "mixed"
"""How the trainers form ``JᵀJ``'s hidden-weight block, for either net: float32 chunks
summed in float64 (:class:`~nao_duet.interaction.nets.SequenceObjective`), half the cost
of the product that dominates an epoch; steps are still accepted on float64 errors."""


@dataclass(frozen=True)
class ModelConfig:
    """How to build and train an interaction model.

    Attributes:
        net: ``"fnn"`` or ``"rnn"``.
        hidden: Number of tanh units.
        history: Previous actor postures in the input window, at most
            :data:`MAX_HISTORY` and fewer than the frames of the shortest training
            recording; None = the paper's default for ``net`` and the recordings'
            interaction (see :func:`default_history`).
        trainer: ``"lm"``, ``"br"``, ``"adam"``, or None = ``lm`` for the FNN, ``br``
            for the Elman net, as the paper.
        actor_features: Feature kind of the actor (``"angles"`` or ``"positions"``).
        reactor_features: Feature kind of the reactor.
        actor_components: PCA axes of the actor's space (None = by variance).
        reactor_components: PCA axes of the reactor's space (None = by variance).
        variance: Fraction of variance a space keeps when its axis count is None.
        fps: Frame rate in Hz the recordings are resampled to.
        val_fraction: Share of training recordings held out for trainlm's early stopping
            (whole recordings, so neighbouring frames do not leak into validation) and
            the blend's share; a trainbr blend holds out at least
            :data:`BLEND_VAL_FRACTION` (see ``shortcut``).
        epochs: Maximum epochs (None = the trainer's default).
        time_limit: Maximum time of the whole fit in seconds, posture spaces and the
            ridge map's cross-validation included (a trainbr net in the ``blend`` trains
            twice: the first run gets half of what is left, the second the rest).
        learning_rate: Adam's step size.
        weight_decay: Adam's L2 penalty.
        scaling: ``"minmax"`` (MATLAB's mapminmax: each column's range to [-1, 1]) or
            ``"symmetric"`` (``-max|z| .. max|z|`` to [-1, 1], so the mean posture, the
            origin of a PCA space, stays at 0 where weight decay pulls the output).
        seed: Seed of the weight initialisation and the validation split, an integer in
            [0, :data:`MAX_SEED`].
        shortcut: ``"blend"`` (default): the paper's net, trained as usual on the
            training part, and the ridge map (``ridge_penalty``), mixed as
            ``s * net + (1 - s) * ridge`` with the net's share ``s`` (0 to 1, steps of
            0.05) chosen by the least posture error on the validation part (held-out
            people, see ``validation``; the ridge map refitted on the training part for
            that choice). On clean data the net wins (s = 1: the paper's net); on the
            real recordings, where a small net does not generalise to new people, the
            blend falls back towards the linear map instead of below it. Stored as the
            net's output layer scaled by ``s`` plus a shortcut of ``1 - s`` times the
            ridge map refitted on all training recordings. Without validation data
            (fewer than two recordings) ``s = 1``. trainbr itself still ignores the
            validation part (MATLAB's semantics), so a trainbr blend holds out at least
            :data:`BLEND_VAL_FRACTION` of the recordings for its share even when
            ``val_fraction`` is 0: the share is chosen with a trainbr net trained on the
            training part, and that net is then trained on, from where it stopped, on
            every recording (twice the training time). Retraining from the initial
            weights instead gave another net than the one the share was chosen for: on
            the dry run's unseen 1.4 m punch, 0.15-0.48 of the response's amplitude over
            six seeds against 0.14-0.23 continued.
            ``"ridge"``: a fixed linear shortcut from the scaled window to
            the scaled output, the ridge solution on all training recordings (penalty
            by ``ridge_penalty``); the net learns the residual,
            its output weights starting at zero (trainlm, Adam), so training starts from
            the linear map and trainlm's best-validation selection can only keep or
            improve it on validation; trainbr starts from the usual small random output
            weights and its weight prior pulls the net towards the linear map (measured:
            with this residual shortcut trainbr's alpha grows without bound on the clean
            synthetic set and crushes the net). ``"none"``: the paper's plain net.
            None (default) = ``"blend"``.
        ridge_penalty: ``"grouped"`` (default): the linear map's penalty by
            cross-validation leaving one participant out at a time (every recording with
            that person; whole recordings where the data name no people), as the
            benchmark tests on people never seen; ``"gcv"``: generalised
            cross-validation (leave one frame out).
        linear_history: Previous actor postures in the window of the blend's linear map;
            None = the net's own window for the FNN, and :data:`RNN_LINEAR_HISTORY` for
            the Elman net, which itself still sees its own 2.
        actor_place: The mapping also reads where the actor stands relative to the
            reactor (:mod:`nao_duet.interaction.place`: the actor's torso in the reactor's body
            frame of the interaction's start, 3 inputs per frame, clipped to the training
            range); predicting then needs the reactor's place (``reactor_place``: the
            recorded reactor's first frame offline, a calibration live).
        mirror: Also train on every recording reflected left for right
            (:mod:`nao_duet.interaction.augment`), both partners together: twice the frames, each
            person seen on both sides. Validation and cross-validation folds keep a
            recording and its mirror together. Given ``reactor_targets`` must then cover
            the mirrors too (see :func:`fit_interaction_model`).
        validation: ``"participants"`` (default): the validation split holds out whole
            participants, drawn at random until at least ``val_fraction`` of the
            recordings are held out, skipping a person who is in every recording left
            (whole recordings when the data name no people, or when no person can be
            held out); ``"recordings"``: random whole recordings, ``val_fraction`` of
            them rounded (at least one).
        min_amplitude: The answer should move at least this much as a person does
            (RMS deviation from its own mean over the recorded reactor's, pooled over
            the validation part): the response layer
            (:mod:`nao_duet.interaction.response`: a gain on the answer, a moving
            average and the timed defender path or the attack-progress template, see
            ``response_kind``) takes, of the choices within
            ``error_budget`` that move that much on held-out people, the one with the
            least posture error (if none does, the one that moves most). Default 0.7: a
            model trained for the least error alone answers unseen people with about
            half a person's movement. 0 with ``smoothing`` 0: no response layer (the
            paper's net as it is).
        error_budget: How much more posture error than the least (relative, on the
            validation part) the response layer may spend on movement. Default 5 %:
            with the timed path, the held-out people's MPJPE stayed within 1.002 x the
            best static baseline (issue 19, docs/results-interaction.md); at 8 % it
            passed 1.03 x on SBU kicking.
        smoothing: Time constant in s of the answer's moving average, applied whenever
            the response layer changes the answer (the answer kept as it is is not
            smoothed: on clean synthetic punches the lag costs error). On the real
            recordings smoothing raised the speed correlation (the tracker's jitter is
            no movement of the person's).
        reaction_delay: The longest reaction delay [s] of the response layer's template
            (it reads the attack's progress that late, so the movement it adds follows
            the attacker's as a person's answer does; issue 19 measured the attacker's
            speed 0.2-0.4 s earlier correlating best with the defender's): the choice on
            the validation part tries 0 to this in steps of :data:`REACTION_DELAY_STEP`,
            with the gains and the smoothing. 0: in step with the attack.
        response_kind: What the response layer adds to the answer (:data:`RESPONSE_KINDS`):
            ``"progress"``, the training reactors' mean residual by the attack's progress;
            ``"timed"``, their typical path played at the speed a causal predictor
            expects of a defender (the default: on people never seen it times the
            answer better, speed correlation 0.16 / 0.26 / 0.28 / 0.19 on SBU and K3HI
            punching and kicking against the template's 0.10 / 0.15 / 0.16 / 0.22);
            ``"either"``, the one the validation part's rule prefers. Files written
            before this option read as ``"progress"``.
    """

    net: str = "fnn"
    hidden: int = 10
    history: int | None = None
    trainer: str | None = None
    actor_features: str = "positions"
    reactor_features: str = "positions"
    actor_components: int | None = None
    reactor_components: int | None = None
    variance: float = 0.9
    fps: float = 30.0
    val_fraction: float = 0.15
    epochs: int | None = None
    time_limit: float = math.inf
    learning_rate: float = 1e-2
    weight_decay: float = 0.0
    scaling: str = "minmax"
    seed: int = 0
    shortcut: str | None = None
    ridge_penalty: str = "grouped"
    validation: str = "participants"
    linear_history: int | None = None
    actor_place: bool = False
    mirror: bool = True
    min_amplitude: float = 0.7
    smoothing: float = 0.1
    error_budget: float = 0.05
    reaction_delay: float = 0.0
    response_kind: str = "timed"

    def __post_init__(self) -> None:
        problems = self._type_problems()
        if problems:
            raise InteractionError("invalid model configuration: " + "; ".join(problems))
        if self.net not in ("fnn", "rnn"):
            problems.append(f"net must be 'fnn' or 'rnn', got {self.net!r}")
        if self.trainer is not None and self.trainer not in TRAINERS:
            problems.append(f"trainer must be one of {', '.join(TRAINERS)}, got {self.trainer!r}")
        if self.hidden < 1:
            problems.append(f"hidden must be >= 1, got {self.hidden}")
        for name in ("history", "linear_history"):
            value = getattr(self, name)
            if value is not None and value < 0:
                problems.append(f"{name} must be >= 0, got {value}")
            elif value is not None and value > MAX_HISTORY:
                problems.append(
                    f"{name} must be <= {MAX_HISTORY} previous postures (MAX_HISTORY), got {value}"
                )
        if not 0 <= self.seed <= MAX_SEED:
            problems.append(f"seed must be in [0, 2**64 - 1], got {self.seed}")
        for name in ("actor_components", "reactor_components"):
            value = getattr(self, name)
            if value is not None and value < 1:
                problems.append(f"{name} must be >= 1, got {value}")
        if self.scaling not in ("minmax", "symmetric"):
            problems.append(f"scaling must be 'minmax' or 'symmetric', got {self.scaling!r}")
        if self.shortcut is not None and self.shortcut not in SHORTCUTS:
            problems.append(
                f"shortcut must be one of {', '.join(SHORTCUTS)}, got {self.shortcut!r}"
            )
        if self.ridge_penalty not in RIDGE_PENALTIES:
            problems.append(
                f"ridge_penalty must be one of {', '.join(RIDGE_PENALTIES)}, "
                f"got {self.ridge_penalty!r}"
            )
        if self.response_kind not in RESPONSE_KINDS:
            problems.append(
                f"response_kind must be one of {', '.join(RESPONSE_KINDS)},"
                f" got {self.response_kind!r}"
            )
        if self.validation not in VALIDATION_SPLITS:
            problems.append(
                f"validation must be one of {', '.join(VALIDATION_SPLITS)}, got {self.validation!r}"
            )
        if not 0.0 < self.variance <= 1.0:
            problems.append(f"variance must be in (0, 1], got {self.variance}")
        if not self.fps > 0:
            problems.append(f"fps must be > 0 Hz, got {self.fps}")
        if not 0.0 <= self.val_fraction < 1.0:
            problems.append(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.epochs is not None and self.epochs < 0:
            problems.append(f"epochs must be >= 0, got {self.epochs}")
        if not self.time_limit > 0:
            problems.append(f"time_limit must be > 0 s, got {self.time_limit}")
        if not 0.0 <= self.min_amplitude <= 2.0:
            problems.append(f"min_amplitude must be in [0, 2], got {self.min_amplitude}")
        if not 0.0 <= self.error_budget <= 1.0:
            problems.append(f"error_budget must be in [0, 1], got {self.error_budget}")
        if not 0.0 <= self.reaction_delay <= 2.0:
            problems.append(f"reaction_delay must be in [0, 2] s, got {self.reaction_delay}")
        if not 0.0 <= self.smoothing <= 2.0:
            problems.append(f"smoothing must be in [0, 2] s, got {self.smoothing}")
        if problems:
            raise InteractionError("invalid model configuration: " + "; ".join(problems))

    def _type_problems(self) -> list[str]:
        """Fields of the wrong type, checked before any comparison can raise TypeError."""
        problems = []
        for name in _INT_FIELDS + _OPTIONAL_INT_FIELDS:
            value = getattr(self, name)
            if not (_is_int(value) or (value is None and name in _OPTIONAL_INT_FIELDS)):
                problems.append(f"{name} must be an integer, got {value!r}")
        for name in _REAL_FIELDS:
            value = getattr(self, name)
            if not _is_real(value):
                problems.append(f"{name} must be a number, got {value!r}")
        for name in _BOOL_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, bool):
                problems.append(f"{name} must be true or false, got {value!r}")
        return problems

    @property
    def resolved_trainer(self) -> str:
        """The trainer actually used."""
        return self.trainer or ("lm" if self.net == "fnn" else "br")

    @property
    def responds(self) -> bool:
        """Whether the model has a response layer (``min_amplitude`` or ``smoothing``)."""
        return self.min_amplitude > 0 or self.smoothing > 0

    @property
    def resolved_shortcut(self) -> str:
        """The linear shortcut actually used."""
        return self.shortcut if self.shortcut is not None else "blend"

    def to_json(self) -> dict[str, Any]:
        """JSON-safe dict (infinite time limit as None)."""
        out = asdict(self)
        out["time_limit"] = None if math.isinf(self.time_limit) else self.time_limit
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_json`; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ModelFileError(f"model config has unknown keys: {', '.join(unknown)}")
        # Files older than an option: not mirrored, no response layer.
        values = {"mirror": False, "min_amplitude": 0.0, "smoothing": 0.0} | dict(data)
        values.setdefault("error_budget", 0.0)
        values.setdefault("reaction_delay", 0.0)
        values.setdefault("response_kind", "progress")  # before the timed path
        if values.get("time_limit") is None:
            values["time_limit"] = math.inf
        try:
            return cls(**values)
        except ModelFileError:
            raise
        except (TypeError, InteractionError) as exc:
            raise ModelFileError(f"model config is malformed: {exc}") from exc


_FEATURE_LOADERS: dict[str, Callable[[dict[str, Any]], PostureFeatures]] = {
    kind: features_from_json for kind in FEATURE_KINDS
}


def register_feature_kind(kind: str, from_json: Callable[[dict[str, Any]], Any]) -> None:
    """Teach :func:`load_model` to rebuild encoders whose ``to_json()["kind"]`` is ``kind``."""
    _FEATURE_LOADERS[kind] = from_json


def _features_from_json(description: Any, role: str) -> PostureFeatures:
    if not isinstance(description, dict) or not isinstance(description.get("kind"), str):
        raise ModelFileError(f"model {role} features must be a dict with a 'kind' string")
    loader = _FEATURE_LOADERS.get(description["kind"])
    if loader is None:
        raise ModelFileError(
            f"model {role} features are of unknown kind {description['kind']!r}; "
            f"known: {', '.join(sorted(_FEATURE_LOADERS))}"
        )
    try:
        return loader(description)
    except InteractionError as exc:
        raise ModelFileError(f"model {role} features: {exc}") from exc


@dataclass
class InteractionModel:
    """Two posture spaces, their encoders and the mapping between them.

    Attributes:
        actor_features: The actor's feature encoder (skeleton -> features).
        reactor_features: The reactor's feature encoder (features -> skeleton).
        actor_space: PCA space of the actor's features.
        reactor_space: PCA space of the reactor's features.
        mapping: The trained net (actor posture window -> reactor posture).
        config: The configuration it was trained with.
        metadata: Joint layout, fps, window, training recordings, versions, training record.
    """

    actor_features: PostureFeatures
    reactor_features: PostureFeatures
    actor_space: PostureSpace
    reactor_space: PostureSpace
    mapping: Mapping
    config: ModelConfig
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        """Frame rate in Hz the model expects its input at."""
        return self.config.fps

    @property
    def reads_place(self) -> bool:
        """Whether the mapping reads the actor's place (``ModelConfig.actor_place``)."""
        return self.mapping.extra_inputs > 0

    def actor_postures(self, actor: np.ndarray) -> np.ndarray:
        """Actor skeletons (T, 15, 3) in metres -> actor postures (T, actor_dim)."""
        return self.actor_space.project(self.actor_features.encode(actor))

    def actor_place(
        self, actor: np.ndarray, reactor_place: ReactorPlace | np.ndarray | None
    ) -> np.ndarray | None:
        """The actor's place (T, 3) [m] relative to the reactor, if the model reads it.

        ``reactor_place``: a :class:`~nao_duet.interaction.place.ReactorPlace`, or a reactor frame
        (15, 3) [m] to take it from (the recorded reactor's first frame).

        Raises:
            InteractionError: The model reads the place and none is given.
        """
        if not self.reads_place:
            return None
        if reactor_place is None:
            raise InteractionError(
                "this model reads where the actor stands relative to the reactor"
                " (actor_place): pass reactor_place, the reactor's first frame or its"
                " ReactorPlace (the robot's torso and heading in the tracker's frame)"
            )
        if not isinstance(reactor_place, ReactorPlace):
            reactor_place = ReactorPlace.from_frame(reactor_place)
        return reactor_place.of_actor(actor)

    def predict_lowdim(
        self, actor: np.ndarray, reactor_place: ReactorPlace | np.ndarray | None = None
    ) -> np.ndarray:
        """Actor skeletons (T, 15, 3) in metres -> predicted reactor postures (T, dim).

        ``reactor_place``: needed by a model that reads the actor's place (see
        :meth:`actor_place`); ignored by others.
        """
        extra = self.actor_place(actor, reactor_place)
        return self.mapping.predict(self.actor_postures(actor), extra)

    def predict_features(
        self, actor: np.ndarray, reactor_place: ReactorPlace | np.ndarray | None = None
    ) -> np.ndarray:
        """Actor skeletons (T, 15, 3) -> predicted reactor features (T, D)."""
        return self.reactor_space.back_project(self.predict_lowdim(actor, reactor_place))

    def predict_sequence(
        self, actor: np.ndarray, reactor_place: ReactorPlace | np.ndarray | None = None
    ) -> np.ndarray:
        """Actor skeletons (T, 15, 3) in metres -> reactor skeletons (T, 15, 3) in metres.

        The reactor is returned in its body frame (torso at the origin), as the
        reactor's encoder decodes it.
        """
        return self.reactor_features.decode(self.predict_features(actor, reactor_place))

    def save(self, path: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
        """Write ``MODEL.json`` and ``MODEL.safetensors``; returns both paths."""
        return save_model(self, path)


def model_paths(path: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """``(MODEL.json, MODEL.safetensors)`` for ``MODEL``, ``MODEL.json`` or ``.safetensors``."""
    p = pathlib.Path(path)
    if p.suffix in (".json", ".safetensors"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".json"), p.with_name(p.name + ".safetensors")


def _scaling_arrays(prefix: str, scaling: MinMaxScaling) -> dict[str, np.ndarray]:
    return {f"{prefix}.low": np.array(scaling.low), f"{prefix}.high": np.array(scaling.high)}


def save_model(
    model: InteractionModel, path: str | pathlib.Path
) -> tuple[pathlib.Path, pathlib.Path]:
    """Write a model as ``MODEL.json`` + ``MODEL.safetensors`` (see the module docstring).

    Raises:
        ModelFileError: The folder does not exist or cannot be written.
    """
    json_path, tensor_path = model_paths(path)
    if not json_path.parent.is_dir():
        raise ModelFileError(f"cannot save model: folder {json_path.parent} does not exist")
    arrays: dict[str, np.ndarray] = {}
    for role, space in (("actor_space", model.actor_space), ("reactor_space", model.reactor_space)):
        arrays.update({f"{role}.{k}": v for k, v in space.to_arrays().items()})
    arrays.update(_scaling_arrays("mapping.input_scaling", model.mapping.input_scaling))
    arrays.update(_scaling_arrays("mapping.output_scaling", model.mapping.output_scaling))
    if model.mapping.linear_scaling is not None:
        arrays.update(_scaling_arrays("mapping.linear_scaling", model.mapping.linear_scaling))
    arrays.update({f"mapping.net.{k}": np.array(v) for k, v in model.mapping.weights.items()})
    if model.mapping.response is not None:
        arrays.update(
            {f"mapping.response.{k}": v for k, v in model.mapping.response.to_arrays().items()}
        )
    arrays = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in arrays.items()}
    try:
        safetensors.numpy.save_file(arrays, str(tensor_path))
        digest = hashlib.sha256(tensor_path.read_bytes()).hexdigest()
        document = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "config": model.config.to_json(),
            "actor_features": model.actor_features.to_json(),
            "reactor_features": model.reactor_features.to_json(),
            "mapping": {
                "kind": model.mapping.kind,
                "history": model.mapping.history,
                "linear_history": model.mapping.linear_history,
                "extra_inputs": model.mapping.extra_inputs,
                "response": model.mapping.response is not None,
            },
            "tensors": {"file": tensor_path.name, "sha256": digest, "keys": sorted(arrays)},
            "metadata": model.metadata,
        }
        json_path.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
    except (OSError, safetensors.SafetensorError) as exc:
        # safetensors writes through a temporary file of its own and reports an unwritable
        # folder (e.g. under /proc) as a SafetensorError, not an OSError.
        raise ModelFileError(f"cannot save model to {json_path}: {exc}") from exc
    return json_path, tensor_path


def _require(document: dict[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in document:
        raise ModelFileError(f"{where}: missing key {key!r}")
    value = document[key]
    # bool is an int subclass: a format_version of true would pass as 1.
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ModelFileError(f"{where}: key {key!r} must be a {kind.__name__}")
    return value


_METADATA_NAME_LISTS = ("interactions", "datasets", "training_recordings", "validation_recordings")
"""Metadata keys that, when present, must be lists of strings (``nao-duet evaluate`` reads
them to split held-out recordings from training ones)."""


def _check_metadata(metadata: dict[str, Any], where: str) -> None:
    for key in _METADATA_NAME_LISTS:
        if key not in metadata:
            continue
        value = metadata[key]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ModelFileError(
                f"{where}: 'metadata' key {key!r} must be a list of strings, got {value!r}"
            )


MAX_MODEL_JSON_BYTES = 64 * 1024 * 1024
"""Largest model JSON read [bytes] (the arrays are in the safetensors file; a model's
JSON is tens of KiB)."""

_MAX_INT_DIGITS = 20
"""Longest integer a model JSON may hold (a 64-bit one has at most 20 digits)."""


def _bounded_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > _MAX_INT_DIGITS:
        raise ModelFileError(f"an integer of {digits} digits (at most {_MAX_INT_DIGITS})")
    return int(text)


def load_model(path: str | pathlib.Path) -> InteractionModel:
    """Read a model saved by :func:`save_model`.

    Args:
        path: ``MODEL``, ``MODEL.json`` or ``MODEL.safetensors``.

    Raises:
        ModelFileError: A file is missing, not JSON / not safetensors, from a newer
            format version, lacks a key, has metadata of the wrong type, does not match
            its recorded checksum, or holds arrays inconsistent with each other. The
            message names the file and the key.
    """
    json_path, tensor_path = model_paths(path)
    where = str(json_path)
    try:
        with open(json_path, "rb") as f:
            data = f.read(MAX_MODEL_JSON_BYTES + 1)
        if len(data) > MAX_MODEL_JSON_BYTES:
            raise ModelFileError(f"over {MAX_MODEL_JSON_BYTES} bytes; a model's JSON is small")
        document = json.loads(data.decode("utf-8"), parse_int=_bounded_int)
    except FileNotFoundError as exc:
        raise ModelFileError(f"model file {json_path} does not exist") from exc
    except (OSError, ValueError, RecursionError, ModelFileError) as exc:  # ValueError: JSON too
        raise ModelFileError(f"model file {json_path} is not readable JSON: {exc}") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT_NAME:
        raise ModelFileError(f"{where} is not a {FORMAT_NAME} file (no matching 'format')")
    version = _require(document, "format_version", int, where)
    if version > FORMAT_VERSION:
        raise ModelFileError(
            f"{where} has format version {version}, newer than this nao-duet reads "
            f"({FORMAT_VERSION}); upgrade nao-duet to load it"
        )
    if version < 1:
        raise ModelFileError(f"{where}: format version {version} is not valid")
    config = ModelConfig.from_json(_require(document, "config", dict, where))
    actor_features = _features_from_json(_require(document, "actor_features", dict, where), "actor")
    reactor_features = _features_from_json(
        _require(document, "reactor_features", dict, where), "reactor"
    )
    mapping_doc = _require(document, "mapping", dict, where)
    tensors_doc = _require(document, "tensors", dict, where)
    metadata = _require(document, "metadata", dict, where)
    _check_metadata(metadata, where)
    expected_digest = _require(tensors_doc, "sha256", str, f"{where} 'tensors'")
    named = tensors_doc.get("file", tensor_path.name)
    if named != tensor_path.name:
        # The arrays are always the file next to the JSON: a different name means the
        # JSON was edited or copied without them.
        raise ModelFileError(
            f"{where} names its arrays {named!r}, but they are always the file next to it,"
            f" {tensor_path.name!r}"
        )
    try:
        raw = tensor_path.read_bytes()
    except FileNotFoundError as exc:
        raise ModelFileError(f"model arrays {tensor_path} do not exist (next to {where})") from exc
    if hashlib.sha256(raw).hexdigest() != expected_digest:
        raise ModelFileError(
            f"model arrays {tensor_path} do not match the checksum in {where}: the file is "
            "damaged or belongs to another model"
        )
    try:
        arrays = safetensors.numpy.load(raw)
    except (safetensors.SafetensorError, ValueError) as exc:
        raise ModelFileError(
            f"model arrays {tensor_path} are not valid safetensors: {exc}"
        ) from exc

    def group(prefix: str) -> dict[str, np.ndarray]:
        out = {k[len(prefix) + 1 :]: v for k, v in arrays.items() if k.startswith(prefix + ".")}
        if not out:
            raise ModelFileError(f"model arrays {tensor_path} lack the {prefix!r} arrays")
        return out

    def scaling(prefix: str) -> MinMaxScaling:
        part = group(prefix)
        if set(part) != {"low", "high"}:
            raise ModelFileError(f"model arrays {tensor_path}: {prefix} needs low and high")
        return MinMaxScaling(part["low"], part["high"])

    try:
        actor_space = PostureSpace.from_arrays(group("actor_space"))
        reactor_space = PostureSpace.from_arrays(group("reactor_space"))
        linear_history = mapping_doc.get("linear_history")
        if linear_history is not None and (
            isinstance(linear_history, bool) or not isinstance(linear_history, int)
        ):
            raise ModelFileError(
                f"model {where} 'mapping' key 'linear_history' must be an integer or null, "
                f"got {linear_history!r}"
            )
        extra_inputs = mapping_doc.get("extra_inputs", 0)  # absent in files before it
        if isinstance(extra_inputs, bool) or not isinstance(extra_inputs, int):
            raise ModelFileError(
                f"model {where} 'mapping' key 'extra_inputs' must be an integer,"
                f" got {extra_inputs!r}"
            )
        if extra_inputs not in (0, PLACE_DIM) or (extra_inputs > 0) != config.actor_place:
            raise ModelFileError(
                f"model {where}: mapping extra_inputs {extra_inputs} does not match the"
                f" config's actor_place {config.actor_place} ({PLACE_DIM} inputs)"
            )
        has_response = mapping_doc.get("response", False)  # absent in files before it
        if not isinstance(has_response, bool) or has_response != config.responds:
            raise ModelFileError(
                f"model {where}: 'mapping' key 'response' {has_response!r} does not match"
                f" the config (min_amplitude {config.min_amplitude}, smoothing"
                f" {config.smoothing}: {'a' if config.responds else 'no'} response layer)"
            )
        response = ResponseLayer.from_arrays(group("mapping.response")) if has_response else None
        mapping = Mapping(
            _require(mapping_doc, "kind", str, f"{where} 'mapping'"),
            _require(mapping_doc, "history", int, f"{where} 'mapping'"),
            scaling("mapping.input_scaling"),
            scaling("mapping.output_scaling"),
            group("mapping.net"),
            linear_history,
            scaling("mapping.linear_scaling") if linear_history is not None else None,
            extra_inputs,
            response,
        )
    except ModelFileError:
        raise
    except InteractionError as exc:
        raise ModelFileError(f"model {where} is inconsistent: {exc}") from exc
    model = InteractionModel(
        actor_features, reactor_features, actor_space, reactor_space, mapping, config, metadata
    )
    _check_consistent(model, where)
    return model


def _check_consistent(model: InteractionModel, where: str) -> None:
    if model.mapping.kind != model.config.net:
        raise ModelFileError(
            f"model {where}: mapping kind {model.mapping.kind!r} does not match the "
            f"config's net {model.config.net!r}"
        )
    hidden = model.mapping.weights["hidden.weight"].shape[0]
    if hidden != model.config.hidden:
        raise ModelFileError(
            f"model {where} is inconsistent: its config says {model.config.hidden} hidden"
            f" units, its arrays hold {hidden}"
        )
    checks = (
        ("actor features", model.actor_features.dim, model.actor_space.feature_dim),
        ("reactor features", model.reactor_features.dim, model.reactor_space.feature_dim),
        ("actor posture", model.actor_space.dim, model.mapping.actor_dim),
        ("reactor posture", model.reactor_space.dim, model.mapping.reactor_dim),
    )
    for what, a, b in checks:
        if a != b:
            raise ModelFileError(f"model {where}: {what} dimension {a} does not match {b}")
    if getattr(model.reactor_features, "lengths", ()) is None:  # it must decode skeletons
        raise ModelFileError(
            f"model {where}: the reactor's angle features have no bone lengths"
            " (reactor_features.bone_lengths_m)"
        )


def _split_validation(n: int, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Recording indices for training and validation (at least one of each if n >= 2)."""
    if n < 2 or fraction <= 0:
        return list(range(n)), []
    order = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, round(fraction * n)), n - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def _people(recordings: Sequence[Recording]) -> list[str] | None:
    """The participants named across the recordings; None unless every one names them."""
    if not recordings or any(not r.participants for r in recordings):
        return None
    return sorted({p for r in recordings for p in r.participants})


def _split_by_participant(
    recordings: Sequence[Recording], fraction: float, seed: int
) -> tuple[list[int], list[int]]:
    """Hold out whole participants (every recording with them), drawn in a seeded order
    until at least ``fraction`` of the recordings are held out; whole recordings (as
    :func:`_split_validation`) when the recordings name no people or holding out one
    person would leave nothing to train on."""
    n = len(recordings)
    people = _people(recordings)
    if n < 2 or fraction <= 0 or people is None or len(people) < 2:
        return _split_validation(n, fraction, seed)
    held: set[str] = set()
    val: list[int] = []
    for person in np.random.default_rng(seed).permutation(people):
        with_person = [
            i for i, r in enumerate(recordings) if (held | {str(person)}) & set(r.participants)
        ]
        if len(with_person) >= n:
            continue  # in every recording left: holding them out leaves nothing to train on
        held.add(str(person))
        val = with_person
        if len(val) >= fraction * n:
            break
    if not val or len(val) >= n:
        return _split_validation(n, fraction, seed)
    return [i for i in range(n) if i not in val], val


def holdout_folds(recordings: Sequence[Recording]) -> list[list[int]]:
    """Cross-validation folds of recording indices, held out the way the benchmark tests.

    One fold per participant (every recording with that person), or one per recording
    where the recordings do not all name their people (or the same people are in every
    one). Folds that would hold out everything are dropped.
    """
    n = len(recordings)
    people = _people(recordings) or []
    folds = [[i for i, r in enumerate(recordings) if p in r.participants] for p in people]
    folds = [f for f in folds if 0 < len(f) < n]
    if not folds:  # nobody named, or the same people everywhere: leave recordings out
        return [[i] for i in range(n)] if n >= 2 else []
    return folds


def _row_masks(lengths: Sequence[int], folds: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """Recording folds as boolean masks over the concatenated rows."""
    owner = np.repeat(np.arange(len(lengths)), lengths)
    return [np.isin(owner, fold) for fold in folds]


def _fit_ridge(
    x: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    folds: Sequence[Sequence[int]],
    penalty: str,
    alpha: float | None = None,
) -> RidgeMap:
    """The ridge map from scaled windows to scaled postures over these recordings
    (``folds``: recording indices held out together, for the ``grouped`` penalty)."""
    masks = None
    if alpha is None and penalty == "grouped":
        masks = _row_masks([len(t) for t in x], folds)
    return RidgeMap.fit(np.concatenate(x), np.concatenate(y), alpha, folds=masks)


def _with_copies(indices: Sequence[int], n: int, copies: int) -> list[int]:
    """Indices of ``n`` originals extended to their ``copies - 1`` augmented copies,
    stored after them (copy ``k`` of recording ``i`` at ``k * n + i``)."""
    return [k * n + i for k in range(copies) for i in indices]


def _blend_share(
    mapping: Mapping,
    ridge: RidgeMap,
    actor_postures: Sequence[np.ndarray],
    places: Sequence[np.ndarray | None],
    windows: Sequence[np.ndarray],
    targets: Sequence[np.ndarray],
    out_scaling: MinMaxScaling,
) -> tuple[float, dict[str, float]]:
    """The net's share ``s`` in ``s * net + (1 - s) * ridge`` with the least error.

    Errors are mean squared distances in the reactor's posture space (unscaled, so they
    follow the posture error, not each axis's [-1, 1] scaling); ties go to the net.

    Returns:
        The share and the validation errors of the net, the linear map and the blend.
    """
    net = np.concatenate(
        [mapping.predict(z, p) for z, p in zip(actor_postures, places, strict=True)]
    )
    linear = out_scaling.invert(ridge.predict(np.concatenate(windows)))
    truth = np.concatenate(targets)
    errors = {
        s: float(np.mean(np.sum((s * net + (1 - s) * linear - truth) ** 2, axis=1)))
        for s in BLEND_GRID
    }
    share = min(errors, key=lambda s: (errors[s], -s))
    return share, {"net": errors[1.0], "linear": errors[0.0], "blend": errors[share]}


def _versions() -> dict[str, str]:
    import scipy

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "torch": torch.__version__,
        "safetensors": safetensors.__version__,
    }


def _history_record(history: list[EpochRecord]) -> list[dict[str, float]]:
    def clean(v: float) -> float | None:
        return None if not math.isfinite(v) else float(v)

    return [
        {"epoch": r.epoch, "perf": clean(r.perf), "vperf": clean(r.vperf), "mu": clean(r.mu)}
        | {k: clean(v) for k, v in r.extra.items()}
        for r in history
    ]


def fit_interaction_model(
    recordings: Sequence[Recording],
    config: ModelConfig | None = None,
    progress: Callable[[EpochRecord], None] | None = None,
    *,
    actor_features: PostureFeatures | None = None,
    reactor_features: PostureFeatures | None = None,
    reactor_targets: Sequence[np.ndarray] | None = None,
) -> InteractionModel:
    """Learn an interaction model from recordings.

    Args:
        recordings: Training recordings (resampled to ``config.fps`` here if needed).
        config: Model and training settings (defaults: the paper's FNN with trainlm).
        progress: Called with each epoch's training record.
        actor_features: An encoder to use for the actor instead of ``config``'s kind.
        reactor_features: An encoder for the reactor (e.g. NAO joint angles).
        reactor_targets: With ``reactor_features``: per recording, the reactor's
            skeleton-like input to that encoder (default: ``recording.reactor``); with
            ``config.mirror``, those of the recordings then those of their mirrors.

    Returns:
        The trained model, with metadata on what trained it.

    Raises:
        InteractionError: No recordings, mixed frame rates after resampling, or bad data.
    """
    cfg = config or ModelConfig()
    if not recordings:
        raise InteractionError("fit_interaction_model needs at least one recording")
    started = time.perf_counter()
    originals = [r.resample(cfg.fps) for r in recordings]
    shortest = min(originals, key=lambda r: r.frames)
    for name in ("history", "linear_history"):
        window = getattr(cfg, name)
        # Longer, every window of that recording would reach into its padded first frame.
        if window is not None and window >= shortest.frames:
            raise InteractionError(
                f"{name} {window} must be shorter than the shortest training recording,"
                f" {shortest.source} ({shortest.frames} frames at {cfg.fps:g} Hz): use at"
                f" most {shortest.frames - 1}"
            )
    copies = 2 if cfg.mirror else 1
    recs = originals + ([mirrored(r) for r in originals] if cfg.mirror else [])
    n_originals = len(originals)
    if reactor_targets is not None and len(reactor_targets) != len(recs):
        mirrors = (
            " then of their mirrors (nao_duet.interaction.augment.mirrored)" if cfg.mirror else ""
        )
        raise InteractionError(
            f"{len(reactor_targets)} reactor targets given for {len(recs)} recordings"
            f" (the targets of the {n_originals} recordings{mirrors})"
        )
    interactions = sorted({r.interaction for r in recs})
    history = cfg.history
    if history is None:
        history = default_history(cfg.net, interactions[0] if len(interactions) == 1 else None)
    a_enc = actor_features or make_features(cfg.actor_features)
    r_enc = reactor_features or make_features(cfg.reactor_features)
    reactor_inputs = (
        list(reactor_targets) if reactor_targets is not None else [r.reactor for r in recs]
    )
    if hasattr(a_enc, "fit"):
        a_enc.fit([r.actor for r in recs])
    if hasattr(r_enc, "fit"):
        r_enc.fit(reactor_inputs)
    actor_feats = [a_enc.encode(r.actor) for r in recs]
    reactor_feats = [r_enc.encode(x) for x in reactor_inputs]
    actor_space = PostureSpace.fit(
        np.concatenate(actor_feats),
        n_components=cfg.actor_components,
        variance=None if cfg.actor_components else cfg.variance,
    )
    reactor_space = PostureSpace.fit(
        np.concatenate(reactor_feats),
        n_components=cfg.reactor_components,
        variance=None if cfg.reactor_components else cfg.variance,
    )
    # The actor's place in the reactor's frame of the first frame (ModelConfig.actor_place).
    places: list[np.ndarray | None] = [
        ReactorPlace.from_frame(r.reactor[0]).of_actor(r.actor) if cfg.actor_place else None
        for r in recs
    ]

    def inputs(f: np.ndarray, place: np.ndarray | None, window: int) -> np.ndarray:
        rows = history_windows(actor_space.project(f), window)
        return rows if place is None else np.hstack([rows, place])

    windows = [inputs(f, p, history) for f, p in zip(actor_feats, places, strict=True)]
    targets = [reactor_space.project(f) for f in reactor_feats]
    n_place = 0 if places[0] is None else np.shape(places[0])[1]

    def fit_scaling(data: np.ndarray, n_place: int = 0) -> MinMaxScaling:
        """mapminmax (or symmetric) bounds; the last ``n_place`` columns are the place."""
        if cfg.scaling != "symmetric":
            return MinMaxScaling.fit(data)
        scaling = MinMaxScaling.fit_symmetric(data)
        if not n_place:
            return scaling
        # The place is not a zero-mean posture: its bounds stay the training range, to
        # which live inputs are clipped (symmetric ones would let -max..max through).
        plain = MinMaxScaling.fit(data)
        low, high = np.array(scaling.low), np.array(scaling.high)
        low[-n_place:], high[-n_place:] = plain.low[-n_place:], plain.high[-n_place:]
        return MinMaxScaling(low, high)

    in_scaling = fit_scaling(np.concatenate(windows), n_place)
    out_scaling = fit_scaling(np.concatenate(targets))
    x = [in_scaling.apply(w) for w in windows]
    y = [out_scaling.apply(t) for t in targets]
    trainer = cfg.resolved_trainer
    shortcut_kind = cfg.resolved_shortcut
    # trainbr does not use validation data (MATLAB disables it); the others stop on it.
    # The blend's share is chosen on held-out data whatever the trainer: a trainbr blend
    # holds some out even at val_fraction 0 (without, its share is 1 and the answer is a
    # bare net's, which depends on the draw of its initial weights: the dry run's unseen
    # punch at 0.37-0.89 of the response's amplitude over six seeds).
    fraction = cfg.val_fraction
    if trainer == "br":
        fraction = max(fraction, BLEND_VAL_FRACTION) if shortcut_kind == "blend" else 0.0
    # Splits and folds are drawn over the originals; a mirror goes where its original goes.
    if cfg.validation == "participants":
        train_idx, val_idx = _split_by_participant(originals, fraction, cfg.seed)
    else:
        train_idx, val_idx = _split_validation(n_originals, fraction, cfg.seed)
    train_idx = _with_copies(train_idx, n_originals, copies)
    val_idx = _with_copies(val_idx, n_originals, copies)
    folds = [_with_copies(f, n_originals, copies) for f in holdout_folds(originals)]
    net = build_net(cfg.net, x[0].shape[1], cfg.hidden, y[0].shape[1], cfg.seed)
    shortcut: dict[str, np.ndarray] = {}
    ridge = None
    # The blend's linear part has its own window (the Elman net's 2 previous postures are
    # too few for a linear map: measured 119.5 mm against 117.5 with the FNN's 10 on K3HI).
    linear_history = history
    if shortcut_kind == "blend":
        linear_history = cfg.linear_history
        if linear_history is None and cfg.net == "rnn":
            linear_history = RNN_LINEAR_HISTORY
        elif linear_history is None:
            linear_history = history
    for name, window, given in (
        ("history", history, cfg.history),
        ("linear_history", linear_history, cfg.linear_history),
    ):
        if given is None and window >= shortest.frames:  # a default; given ones are checked above
            raise InteractionError(
                f"the default {name} {window} ({cfg.net}, {', '.join(interactions)}) must be"
                f" shorter than the shortest training recording, {shortest.source}"
                f" ({shortest.frames} frames at {cfg.fps:g} Hz): set {name} to at most"
                f" {shortest.frames - 1}"
            )
    x_linear, linear_scaling = x, None
    if linear_history != history:
        linear_windows = [
            inputs(f, p, linear_history) for f, p in zip(actor_feats, places, strict=True)
        ]
        linear_scaling = fit_scaling(np.concatenate(linear_windows), n_place)
        x_linear = [linear_scaling.apply(w) for w in linear_windows]
    if shortcut_kind in ("ridge", "blend"):
        # On every training recording: the closed form needs no validation split (its
        # penalty is chosen by cross-validation).
        ridge = _fit_ridge(x_linear, y, folds, cfg.ridge_penalty)
    if shortcut_kind == "ridge":
        shortcut = {"shortcut.weight": ridge.weights.T, "shortcut.bias": ridge.bias}
        # The net learns what the linear map leaves.
        y = [t - ridge.predict(w) for w, t in zip(x, y, strict=True)]
        if trainer != "br":
            # Start as exactly the linear map. Not for trainbr: with zero output weights
            # its hidden layer has no gradient, the effective parameters fall to zero and
            # alpha crushes every weight (measured: all weights ~1e-80 by epoch 7).
            with torch.no_grad():
                net.output.weight.zero_()
                net.output.bias.zero_()
    problem = SequenceObjective(
        net,
        [x[i] for i in train_idx],
        [y[i] for i in train_idx],
        [x[i] for i in val_idx],
        [y[i] for i in val_idx],
        gram_precision=GRAM_PRECISION,
    )
    refit = trainer == "br" and shortcut_kind == "blend" and bool(val_idx)
    # A trainbr blend trains twice (see ModelConfig.shortcut): the first run gets half of
    # what is left, the second the rest.

    def remaining(share: float = 1.0) -> float:
        # The budget is the whole fit's: posture spaces, ridge CV and both runs, less 2 %
        # for what follows the last run (a trainer stops within one epoch of its limit).
        left = 0.98 * cfg.time_limit - (time.perf_counter() - started)
        return max(left * share, 0.05 * cfg.time_limit)

    result = _train(trainer, problem, cfg, progress, remaining(0.5 if refit else 1.0))
    set_flat_weights(net, result.weights)
    blend: dict[str, Any] = {}
    share = 1.0  # the net's share of the output (1 unless blended)
    held_out_answers = None  # the blend's parts fitted without the validation part
    if shortcut_kind == "blend":
        blend_errors: dict[str, float] = {}
        if val_idx:
            plain = Mapping(
                cfg.net,
                history,
                in_scaling,
                out_scaling,
                net_arrays(net),
                extra_inputs=PLACE_DIM if cfg.actor_place else 0,
            )
            part = _fit_ridge(
                [x_linear[i] for i in train_idx],
                [y[i] for i in train_idx],
                [],
                cfg.ridge_penalty,
                alpha=ridge.alpha,
            )
            share, blend_errors = _blend_share(
                plain,
                part,
                [actor_space.project(actor_feats[i]) for i in val_idx],
                [places[i] for i in val_idx],
                [x_linear[i] for i in val_idx],
                [targets[i] for i in val_idx],
                out_scaling,
            )

            def held_out_answers(i: int, s: float = share) -> np.ndarray:
                net_part = plain.predict(actor_space.project(actor_feats[i]), places[i])
                return s * net_part + (1 - s) * out_scaling.invert(part.predict(x_linear[i]))

        chooser = None
        if refit and share > 0:
            # trainbr needs no validation data: the share was chosen with a net trained
            # on the training part; that net is trained on, from where it stopped, on
            # every recording, so the net kept is still the one the share was chosen for.
            chooser = {"epochs": result.epochs, "stop_reason": result.stop_reason}
            problem = SequenceObjective(net, x, y, gram_precision=GRAM_PRECISION)
            result = _train(trainer, problem, cfg, progress, remaining())
            set_flat_weights(net, result.weights)
        shortcut = {
            "shortcut.weight": (1.0 - share) * ridge.weights.T,
            "shortcut.bias": (1.0 - share) * ridge.bias,
        }
        blend = {
            "net_share": share,
            "validation_mse": blend_errors,
            "chooser": chooser,
            "linear_history": linear_history,
        }
    arrays = net_arrays(net)
    arrays["output.weight"] = share * arrays["output.weight"]
    arrays["output.bias"] = share * arrays["output.bias"]
    mapping = Mapping(
        cfg.net,
        history,
        in_scaling,
        out_scaling,
        arrays | shortcut,
        linear_history if linear_scaling is not None else None,
        linear_scaling,
        PLACE_DIM if cfg.actor_place else 0,
    )
    response_record = None
    if cfg.responds:
        actor_z = [actor_space.project(f) for f in actor_feats]
        answers = held_out_answers or (
            lambda i: mapping.predict(actor_z[i], places[i])  # noqa: B023 (used at once)
        )
        layer, response_record = _fit_response(
            cfg,
            mapping,
            answers,
            actor_z,
            places,
            targets,
            [f - reactor_space.mean for f in reactor_feats],
            reactor_space.components,
            train_idx,
            val_idx,
            # The timed path measures the reactor's speed as the evaluation does: joints.
            POSITION_JOINTS if r_enc.kind == "positions" else 0,
        )
        mapping = replace(mapping, response=layer)
    metadata = {
        "joints": list(HUMAN_JOINTS),
        "fps": cfg.fps,
        "history": history,
        "interactions": interactions,
        "training_recordings": [r.source for r in originals],
        "validation_recordings": [recs[i].source for i in val_idx if i < n_originals],
        "mirrored": cfg.mirror,
        "datasets": sorted({r.dataset for r in recs}),
        "actor_dim": actor_space.dim,
        "reactor_dim": reactor_space.dim,
        "variance_retained": {
            "actor": actor_space.variance_retained,
            "reactor": reactor_space.variance_retained,
        },
        "trainer": trainer,
        "shortcut": shortcut_kind,
        "ridge_alpha": None if ridge is None else ridge.alpha,
        "blend": blend or None,
        "response": response_record,
        "training": {
            "stop_reason": result.stop_reason,
            "epochs": result.epochs,
            "best_epoch": result.best_epoch,
            "train_seconds": result.seconds,
            "total_seconds": time.perf_counter() - started,
            "record": _history_record(result.history),
        },
        "versions": _versions(),
    }
    return InteractionModel(a_enc, r_enc, actor_space, reactor_space, mapping, cfg, metadata)


def _fit_response(
    cfg: ModelConfig,
    mapping: Mapping,
    held_out_answer: Callable[[int], np.ndarray],
    actor_z: Sequence[np.ndarray],
    places: Sequence[np.ndarray | None],
    targets: Sequence[np.ndarray],
    centred_features: Sequence[np.ndarray],
    components: np.ndarray,
    train_idx: Sequence[int],
    val_idx: Sequence[int],
    joints: int,
) -> tuple[ResponseLayer, dict[str, Any]]:
    """The response layer (:mod:`nao_duet.interaction.response`) and its record.

    ``joints``: the reactor features are that many joints' positions (0: other features;
    :func:`nao_duet.interaction.timed_path.feature_speed`).

    Gains and smoothing are chosen on the validation part with answers fitted without it
    (``held_out_answer``: the blend's parts trained on the training part); the template
    kept is then refitted on every recording with the final mapping's answers. Without a
    validation part: gain 1, no template, the configured smoothing.
    """
    alpha = alpha_for(cfg.smoothing, cfg.fps)
    # Reaction delays tried [frames]: 0 to cfg.reaction_delay in steps of 0.1 s.
    step = max(1, round(REACTION_DELAY_STEP * cfg.fps))
    delays = tuple(range(0, round(cfg.reaction_delay * cfg.fps) + 1, step))
    delay = 0
    everything = range(len(actor_z))
    scale = _progress_scale([actor_z[i] for i in everything])
    record: dict[str, Any] = {}
    gain, template_gain, kind = 1.0, 0.0, PROGRESS_TEMPLATE
    kinds = {
        "progress": (PROGRESS_TEMPLATE,),
        "timed": (TIMED_PATH,),
        "either": (PROGRESS_TEMPLATE, TIMED_PATH),
    }[cfg.response_kind]
    if val_idx:

        def parts(indices: Sequence[int], truths: Sequence[np.ndarray]) -> tuple:
            return (
                [held_out_answer(i) for i in indices],
                [actor_z[i] for i in indices],
                [truths[i] for i in indices],
            )

        choice = choose(
            parts(train_idx, targets),
            parts(val_idx, centred_features),
            components,
            cfg.min_amplitude,
            [alpha],
            cfg.error_budget,
            delays,
            kinds,
            joints,
        )
        gain, template_gain, alpha, delay, kind = (
            choice.layer.gain,
            choice.layer.template_gain,
            choice.layer.alpha,
            choice.layer.delay,
            choice.layer.kind,
        )
        record = choice.record
    if kind == TIMED_PATH:  # refitted on every recording, as the template below
        timed = fit_timed(actor_z, targets, components, joints, scale)
        layer = replace(timed, gain=gain, template_gain=template_gain, alpha=alpha)
        return layer, record | {"layer": layer.describe()}
    plain = [mapping.predict(actor_z[i], places[i]) for i in everything]
    residuals = [targets[i] - _smooth(plain[i], alpha) for i in everything]
    template = fit_template(actor_z, residuals, scale, delay=delay)
    layer = ResponseLayer(gain, template_gain, alpha, scale, template, delay=delay)
    return layer, record | {"layer": layer.describe()}


def _train(
    trainer: str,
    problem: SequenceObjective,
    cfg: ModelConfig,
    progress: Callable[[EpochRecord], None] | None,
    time_limit: float | None = None,
) -> TrainResult:
    limit = cfg.time_limit if time_limit is None else time_limit
    epochs = {} if cfg.epochs is None else {"epochs": cfg.epochs}
    if trainer == "br" and cfg.epochs is None:
        epochs = {"epochs": br_epoch_budget(problem.n_errors, problem.n_weights)}
    if trainer == "lm":
        return train_lm(problem, problem.w0, LmConfig(time_limit=limit, **epochs), progress)
    if trainer == "br":
        return train_br(problem, problem.w0, BrConfig(time_limit=limit, **epochs), progress)
    adam = AdamConfig(
        time_limit=limit,
        learning_rate=cfg.learning_rate,
        weight_decay=cfg.weight_decay,
        seed=cfg.seed,
        **epochs,
    )
    return train_adam(problem, problem.w0, adam, progress)
