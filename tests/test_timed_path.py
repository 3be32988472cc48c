"""The timed defender path: live equals batch, the predictor is causal and learns a
defender's own timing, the path is even in speed, the layer round-trips and is validated."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from nao_duet.interaction import timed_path
from nao_duet.interaction.exceptions import InteractionError
from nao_duet.interaction.model import ModelConfig, fit_interaction_model, load_model
from nao_duet.interaction.responder import Responder
from nao_duet.interaction.response import (
    PROGRESS_TEMPLATE,
    TIMED_PATH,
    ResponseLayer,
    choose,
    fit_timed,
    progress_scale,
)
from nao_duet.interaction.synthetic import sparring_set


def _bump(frames: int, at: float, width: float = 4.0) -> np.ndarray:
    return np.exp(-0.5 * ((np.arange(frames) - at) / width) ** 2)


def _pairs(count: int, lag: int = 8, seed: int = 0):
    """An attacker striking at a random time; a defender moving ``lag`` frames later,
    along one direction, by an amount of its own (2-D postures, identity features)."""
    rng = np.random.default_rng(seed)
    actors, defenders = [], []
    for _ in range(count):
        frames, at = 70, rng.uniform(15, 40)
        speed = _bump(frames, at)
        actors.append(np.cumsum(np.outer(speed, [1.0, 0.3]), axis=0))
        reach = rng.uniform(0.8, 1.2)
        out = np.cumsum(_bump(frames, at + lag, 5.0)) / 12.5 * reach
        defenders.append(np.outer(out, [0.0, 1.0]) + 0.002 * rng.normal(size=(frames, 2)))
    return actors, defenders


def _timed_layer(seed: int = 0) -> tuple[ResponseLayer, list[np.ndarray]]:
    actors, defenders = _pairs(12, seed=seed)
    layer = fit_timed(actors, defenders, np.eye(2), 0, progress_scale(actors))
    return replace(layer, gain=0.8, template_gain=1.4, alpha=0.5), actors


def test_live_steps_equal_the_batch_answer_and_reset_forgets():
    layer, actors = _timed_layer()
    rng = np.random.default_rng(1)
    for actor in actors[:3]:
        answers = rng.normal(size=(len(actor), 2))
        batch = layer.apply(answers, actor)
        state = layer.state()
        live = np.array([state.step(a, z) for a, z in zip(answers, actor, strict=True)])
        np.testing.assert_allclose(live, batch, atol=1e-9)
        state.reset()
        again = np.array([state.step(a, z) for a, z in zip(answers, actor, strict=True)])
        np.testing.assert_allclose(again, batch, atol=1e-9)


def test_the_speed_features_are_causal():
    actors, _ = _pairs(2, seed=3)
    scale = progress_scale(actors)
    actor = actors[0]
    changed = actor.copy()
    changed[40:] += np.linspace(0.0, 5.0, len(actor) - 40)[:, None]
    before = timed_path.speed_features(actor, scale)
    after = timed_path.speed_features(changed, scale)
    np.testing.assert_array_equal(before[:41], after[:41])
    assert not np.array_equal(before[41:], after[41:])
    assert before.shape == (len(actor), timed_path.FEATURES)


def test_the_predictor_learns_when_the_defender_moves_after_the_attack():
    actors, defenders = _pairs(16, lag=8)
    scale = progress_scale(actors)
    speeds = [timed_path.feature_speed(d, np.eye(2), 0) for d in defenders]
    weights = timed_path.fit_speed_predictor(actors, speeds, scale)
    test_actors, test_defenders = _pairs(6, lag=8, seed=9)
    correlations, lags = [], []
    for actor, defender in zip(test_actors, test_defenders, strict=True):
        predicted = (timed_path.speed_features(actor, scale) @ weights)[1:]
        recorded = timed_path.feature_speed(defender, np.eye(2), 0)
        correlations.append(np.corrcoef(predicted, recorded)[0, 1])
        attack = np.linalg.norm(np.diff(actor, axis=0), axis=1)
        lags.append(int(np.argmax(predicted)) - int(np.argmax(attack)))
    assert min(correlations) > 0.8
    # It expects the defender after the attacker, not in step with it.
    assert all(3 <= lag <= 13 for lag in lags), lags


def test_the_path_is_even_in_speed_and_runs_from_start_to_end():
    _, defenders = _pairs(12)
    path = timed_path.fit_path(defenders, np.eye(2), 0)
    assert path.shape == (timed_path.PATH_POINTS, 2)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.std() < 0.05 * steps.mean()
    # From where the defenders start (about 0) to where they end (about 1 along y).
    assert path[0, 1] < 0.2 and path[-1, 1] > 0.8


def test_joint_speed_is_the_mean_norm_over_joints():
    rng = np.random.default_rng(4)
    postures = rng.normal(size=(5, 6))
    # Two joints' 3-D positions: each step's speed is the mean of their two norms.
    expected = np.linalg.norm(np.diff(postures, axis=0).reshape(4, 2, 3), axis=-1).mean(axis=1)
    np.testing.assert_allclose(timed_path.feature_speed(postures, np.eye(6), 2), expected)


def test_the_phase_folds_back_and_forth():
    np.testing.assert_allclose(
        timed_path.folded(np.array([0.0, 0.25, 1.0, 1.5, 2.0, 2.75])),
        [0.0, 0.25, 1.0, 0.5, 0.0, 0.75],
    )


def test_layer_round_trips_and_old_arrays_read_as_the_progress_template():
    layer, actors = _timed_layer()
    back = ResponseLayer.from_arrays(layer.to_arrays())
    assert back.kind == TIMED_PATH and back.phase_total == layer.phase_total
    answers = np.zeros((len(actors[0]), 2))
    np.testing.assert_array_equal(back.apply(answers, actors[0]), layer.apply(answers, actors[0]))
    old = {"params": np.array([1.0, 0.5, 0.2, 0.3, 1.5, 2.0]), "template": np.zeros((4, 2))}
    read = ResponseLayer.from_arrays(old)
    assert read.kind == PROGRESS_TEMPLATE and read.delay == 2 and read.speed_weights.size == 0


def test_layer_refuses_bad_kinds_and_weights():
    layer, _ = _timed_layer()
    with pytest.raises(InteractionError, match="response kind must be 0"):
        replace(layer, kind=2)
    with pytest.raises(InteractionError, match="speed_weights must hold 69 values for kind 1"):
        replace(layer, speed_weights=np.zeros(3))
    with pytest.raises(InteractionError, match="speed_weights must hold 0 values for kind 0"):
        replace(layer, kind=PROGRESS_TEMPLATE)
    with pytest.raises(InteractionError, match="phase_total must be > 0"):
        replace(layer, phase_total=0.0)
    with pytest.raises(InteractionError, match="NaN or infinite"):
        replace(layer, speed_weights=np.full(timed_path.FEATURES, np.nan))
    arrays = layer.to_arrays()
    arrays["params"][6] = 0.5
    with pytest.raises(InteractionError, match="response kind must be a whole number"):
        ResponseLayer.from_arrays(arrays)


def test_the_choice_can_take_the_timed_path():
    actors, defenders = _pairs(16)
    still = [np.zeros_like(d) for d in defenders]  # a mapping that answers the mean
    train = (still[:10], actors[:10], defenders[:10])
    validation = (still[10:], actors[10:], defenders[10:])
    chosen = choose(train, validation, np.eye(2), 0.7, [0.0], 0.03, kinds=(TIMED_PATH,))
    assert chosen.layer.kind == TIMED_PATH and chosen.record["chosen"]["kind"] == TIMED_PATH
    assert chosen.layer.template_gain > 0
    # The timed path answers a held-out defender better than standing still does.
    answer = chosen.layer.apply(still[12], actors[12])
    assert np.abs(answer - defenders[12]).mean() < 0.6 * np.abs(defenders[12]).mean()


def test_a_timed_model_saves_loads_and_answers_live_as_in_batch(tmp_path):
    config = ModelConfig(epochs=5, response_kind="timed")
    model = fit_interaction_model(sparring_set("punching", (1.1, 1.4, 1.7)), config)
    assert model.mapping.response.kind == TIMED_PATH
    model.save(tmp_path / "m")
    loaded = load_model(tmp_path / "m")
    assert loaded.config.response_kind == "timed"
    actor = sparring_set("punching", (1.25,))[0].actor
    np.testing.assert_array_equal(loaded.predict_lowdim(actor), model.predict_lowdim(actor))
    responder = Responder(loaded)
    live = np.array([responder.push(frame).posture for frame in actor])
    np.testing.assert_allclose(live, model.predict_lowdim(actor), atol=1e-9)


def test_a_bad_response_kind_is_a_clear_error():
    with pytest.raises(InteractionError, match="response_kind must be one of progress, timed"):
        ModelConfig(response_kind="fast")


def test_defenders_that_never_move_give_a_path_that_adds_nothing():
    actors, _ = _pairs(4)
    standing = [np.zeros((len(a), 2)) for a in actors]
    layer = fit_timed(actors, standing, np.eye(2), 0, progress_scale(actors))
    np.testing.assert_array_equal(layer.template, np.zeros((timed_path.PATH_POINTS, 2)))
    answers = np.ones((len(actors[0]), 2))
    np.testing.assert_allclose(
        replace(layer, template_gain=2.0).apply(answers, actors[0]), answers, atol=1e-12
    )


def test_the_choice_refuses_an_unknown_kind():
    actors, defenders = _pairs(4)
    part = (defenders, actors, defenders)
    with pytest.raises(InteractionError, match=r"unknown kinds \[7\]"):
        choose(part, part, np.eye(2), 0.7, [0.0], 0.03, kinds=(7,))
