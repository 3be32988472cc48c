"""The response layer: live equals batch, progress is causal, the choice obeys its budget."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from nao_duet.interaction.exceptions import InteractionError
from nao_duet.interaction.model import (
    ModelConfig,
    ModelFileError,
    fit_interaction_model,
    load_model,
    paper_config,
)
from nao_duet.interaction.responder import Responder
from nao_duet.interaction.response import (
    ResponseLayer,
    alpha_for,
    choose,
    fit_template,
    path_length,
    progress_scale,
)
from nao_duet.interaction.synthetic import sparring_set


def _layer(rng, alpha=0.6, template_gain=1.5):
    return ResponseLayer(1.3, template_gain, alpha, 0.5, rng.normal(size=(6, 3)), top=1.5)


def test_live_steps_equal_the_batch_answer_and_reset_forgets():
    rng = np.random.default_rng(0)
    layer = _layer(rng)
    answers, actor = rng.normal(size=(40, 3)), np.cumsum(rng.normal(size=(40, 4)), axis=0)
    batch = layer.apply(answers, actor)
    state = layer.state()
    live = np.array([state.step(a, z) for a, z in zip(answers, actor, strict=True)])
    np.testing.assert_allclose(live, batch, atol=1e-12)
    state.reset()
    again = np.array([state.step(a, z) for a, z in zip(answers, actor, strict=True)])
    np.testing.assert_allclose(again, batch, atol=1e-12)


@pytest.mark.parametrize("delay", [1, 6])
def test_a_delayed_template_follows_the_attack_by_its_delay_live_and_in_batch(delay):
    rng = np.random.default_rng(2)
    prompt = _layer(rng, alpha=0.0)
    late = replace(prompt, gain=0.0, delay=delay)
    answers, actor = rng.normal(size=(40, 3)), np.cumsum(rng.normal(size=(40, 4)), axis=0)
    on_time = replace(prompt, gain=0.0).apply(answers, actor)
    out = late.apply(answers, actor)
    # The template's movement of frame t is the undelayed one of frame t - delay.
    np.testing.assert_allclose(out[delay:], on_time[:-delay], atol=1e-12)
    np.testing.assert_allclose(out[:delay], np.tile(on_time[0], (delay, 1)), atol=1e-12)
    state = late.state()
    live = np.array([state.step(a, z) for a, z in zip(answers, actor, strict=True)])
    np.testing.assert_allclose(live, out, atol=1e-12)
    stored = ResponseLayer.from_arrays(late.to_arrays())
    assert stored.delay == delay
    # A file written before the delay holds five params: read as delay 0.
    old = {"params": late.to_arrays()["params"][:5], "template": late.template}
    assert ResponseLayer.from_arrays(old).delay == 0


def test_fit_template_bins_each_residual_by_the_progress_delay_frames_before():
    actor = [np.arange(20.0)[:, None] * np.ones((1, 2))]
    residual = [np.arange(20.0)[:, None]]
    scale = 1.0 / path_length(actor[0])[-1]
    on_time = fit_template(actor, residual, scale, bins=4, top=1.0)
    late = fit_template(actor, residual, scale, bins=4, top=1.0, delay=5)
    # The same residuals, each binned 5 frames earlier in the attack: later on average.
    assert np.all(late[:3, 0] > on_time[:3, 0])


def test_choice_finds_the_reaction_delay_of_a_defender_who_answers_late():
    # Attacks of different speeds; the defender's answer (a bump) follows the attack's
    # progress 6 frames late, so only the delayed template times it on every speed.
    def exchange(speed: float) -> tuple[np.ndarray, np.ndarray]:
        frames = np.arange(60.0)
        travel = np.clip((frames - 10) * speed, 0.0, 1.0)
        late = travel[np.maximum(np.arange(60) - 6, 0)]
        actor = np.stack([travel, np.zeros(60)], axis=1)
        return actor, np.stack([np.sin(np.pi * late), np.zeros(60)], axis=1)

    train = [exchange(v) for v in (0.03, 0.05, 0.08)]
    test = [exchange(v) for v in (0.04, 0.06)]

    def part(pairs):
        return [np.zeros((60, 2)) for _ in pairs], [a for a, _ in pairs], [t for _, t in pairs]

    chosen = choose(part(train), part(test), np.eye(2), 0.7, [0.0], 0.03, delays=(0, 3, 6, 9))
    assert chosen.layer.delay == 6 and chosen.record["chosen"]["delay"] == 6
    assert chosen.layer.template_gain > 0


def test_progress_is_causal_and_zero_until_the_actor_moves():
    rng = np.random.default_rng(1)
    layer = _layer(rng, alpha=0.0)
    still = np.zeros((5, 4))
    moving = np.vstack([still, np.cumsum(rng.normal(size=(10, 4)), axis=0)])
    answers = np.zeros((15, 3))
    out = layer.apply(answers, moving)
    # Before the actor moves: the template's first bin, whatever comes later.
    np.testing.assert_allclose(out[:5], np.tile(1.5 * layer.template[0], (5, 1)))
    np.testing.assert_allclose(layer.apply(answers[:8], moving[:8]), out[:8])
    assert path_length(moving)[4] == 0.0 and path_length(moving)[-1] > 0
    # Far beyond the template's range the last bin is held.
    np.testing.assert_allclose(layer.template_at(np.array([99.0]))[0], layer.template[-1])


def test_template_is_the_mean_residual_by_progress():
    actor = [np.arange(11.0)[:, None]]  # path length 0..10
    residual = [np.arange(11.0)[:, None] * 2.0]
    scale = progress_scale(actor)
    assert scale == pytest.approx(0.1)
    template = fit_template(actor, residual, scale, bins=2, top=1.0)
    # Progress 0..0.4 in bin 0, 0.5..1.0 in bin 1 (the end folds into the last bin).
    np.testing.assert_allclose(
        template[:, 0], [np.mean([0, 2, 4, 6, 8]), np.mean([10, 12, 14, 16, 18, 20])]
    )


def _choice_data():
    """A reactor that moves with the attack's progress; answers that do not move."""
    t = np.linspace(0.0, 1.0, 30)
    actor = [np.stack([t * k, t], axis=1) for k in (1.0, 1.1, 0.9)]
    truth = [np.stack([np.sin(np.pi * t), np.zeros_like(t)], axis=1) for _ in actor]
    answers = [np.zeros((30, 2)) for _ in actor]
    return answers, actor, truth


def test_choice_moves_within_the_budget_and_not_beyond():
    answers, actor, truth = _choice_data()
    components = np.eye(2)
    train = (answers[:2], actor[:2], truth[:2])
    validation = (answers[2:], actor[2:], truth[2:])
    moving = choose(train, validation, components, 0.7, [0.0], error_budget=0.03)
    # The template is the response itself: moving is the least error here, and enough.
    assert moving.layer.template_gain > 0
    assert moving.record["chosen"]["amplitude"] >= 0.7
    assert moving.record["chosen"]["error"] <= 1.03 * moving.record["least_error"]["error"]
    # Truth that the template cannot time: moving costs error, a zero budget refuses it.
    shuffled = (answers[2:], actor[2:], [np.roll(truth[2], 15, axis=0)])
    still = choose(train, shuffled, components, 0.7, [0.0], error_budget=0.0)
    assert still.record["chosen"] == still.record["least_error"]
    assert still.record["chosen"]["amplitude"] < 0.7
    bold = choose(train, shuffled, components, 0.7, [0.0], error_budget=1.0)
    assert bold.record["chosen"]["amplitude"] >= 0.7
    assert bold.record["chosen"]["error"] > still.record["chosen"]["error"]


def test_layer_refuses_bad_values():
    with pytest.raises(InteractionError, match="alpha must be in"):
        ResponseLayer(1.0, 0.0, 1.0, 1.0, np.zeros((2, 2)))
    with pytest.raises(InteractionError, match="NaN or infinite"):
        ResponseLayer(np.nan, 0.0, 0.0, 1.0, np.zeros((2, 2)))
    with pytest.raises(InteractionError, match="params must be 8 values"):
        ResponseLayer.from_arrays({"params": np.zeros(3), "template": np.zeros((2, 2))})
    with pytest.raises(InteractionError, match="delay must be a whole number of frames"):
        ResponseLayer(1.0, 0.0, 0.0, 1.0, np.zeros((2, 2)), delay=-1)
    assert alpha_for(0.0, 30.0) == 0.0 and 0 < alpha_for(0.1, 30.0) < 1


@pytest.fixture(scope="module")
def model():
    return fit_interaction_model(sparring_set("punching", (1.1, 1.4, 1.7)), ModelConfig(epochs=5))


def test_default_model_has_the_layer_and_the_paper_preset_has_none(model):
    assert ModelConfig().responds and not paper_config("fnn").responds
    assert model.mapping.response is not None
    record = model.metadata["response"]
    assert (
        record["chosen"]["error"]
        <= (1 + model.config.error_budget) * record["least_error"]["error"] + 1e-12
    )
    # Without the layer the mapping answers as before: the layer is what differs.
    actor = sparring_set("punching", (1.25,))[0].actor
    z = model.actor_postures(actor)
    plain = model.mapping.without_response().predict(z)
    np.testing.assert_allclose(model.predict_lowdim(actor), model.mapping.response.apply(plain, z))


def test_saved_layer_loads_and_the_responder_matches_the_batch(model, tmp_path):
    model.save(tmp_path / "m")
    loaded = load_model(tmp_path / "m")
    actor = sparring_set("punching", (1.25,))[0].actor
    np.testing.assert_array_equal(loaded.predict_lowdim(actor), model.predict_lowdim(actor))
    responder = Responder(loaded)
    live = np.array([responder.push(frame).posture for frame in actor])
    np.testing.assert_allclose(live, model.predict_lowdim(actor), atol=1e-9)
    # A file whose config asks for the layer but whose mapping says it has none.
    path = tmp_path / "m.json"
    doc = json.loads(path.read_text())
    doc["mapping"]["response"] = False
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="'response' False does not match the config"):
        load_model(tmp_path / "m")


def test_an_answer_that_already_moves_enough_is_kept_as_it_is():
    answers, actor, truth = _choice_data()
    # A net that answers (nearly) right: the layer may not touch it.
    rng = np.random.default_rng(3)
    good = [t + 0.01 * rng.normal(size=t.shape) for t in truth]
    train = (good[:2], actor[:2], truth[:2])
    validation = (good[2:], actor[2:], truth[2:])
    kept = choose(train, validation, np.eye(2), 0.7, [0.0, 0.7], error_budget=0.03)
    chosen = kept.record["chosen"]
    assert (chosen["gain"], chosen["template_gain"], chosen["alpha"]) == (1.0, 0.0, 0.0)
    np.testing.assert_allclose(kept.layer.apply(good[2], actor[2]), good[2])
