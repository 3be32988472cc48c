"""The default blend of the net with the linear map, and validation by held-out people."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from nao_duet.interaction.augment import mirrored
from nao_duet.interaction.exceptions import InteractionError
from nao_duet.interaction.mapping import Mapping
from nao_duet.interaction.model import (
    BLEND_GRID,
    BLEND_VAL_FRACTION,
    RNN_LINEAR_HISTORY,
    ModelConfig,
    _split_by_participant,
    fit_interaction_model,
    holdout_folds,
    load_model,
)
from nao_duet.interaction.nets import MinMaxScaling
from nao_duet.interaction.ridge import GROUPED_GRID, RidgeMap
from nao_duet.interaction.synthetic import sparring_set
from nao_duet.interaction.windows import history_windows


def _with_people(recordings, people):
    """The same recordings, each credited to a (actor, reactor) pair of ``people``."""
    return [replace(r, participants=people[i % len(people)]) for i, r in enumerate(recordings)]


@pytest.fixture(scope="module")
def recordings():
    return sparring_set("punching", heights=(1.1, 1.4, 1.7), speeds=(1.0, 1.25))


PAIRS = [("a", "b"), ("a", "c"), ("b", "c"), ("d", "a"), ("d", "b"), ("c", "d")]


def test_participant_split_holds_out_whole_people(recordings):
    recs = _with_people(recordings, PAIRS)
    for seed in range(5):
        train, val = _split_by_participant(recs, 0.2, seed)
        assert train and val and sorted(train + val) == list(range(len(recs)))
        seen = set().union(*(recs[i].participants for i in train))
        held = set().union(*(recs[i].participants for i in val)) - seen
        # Each validation recording has a person training never saw, and every recording
        # with such a person is in validation.
        assert held and all(held & set(recs[i].participants) for i in val)
        assert len(val) >= 0.2 * len(recs)


def test_participant_split_falls_back_to_recordings_without_people(recordings):
    # The synthetic set names nobody; one person in every recording cannot be held out.
    for recs in (recordings, _with_people(recordings, [("a", "b"), ("a", "c")])):
        train, val = _split_by_participant(recs, 0.2, 0)
        assert train and val and sorted(train + val) == list(range(len(recs)))


def test_holdout_folds_are_one_per_person_or_one_per_recording(recordings):
    recs = _with_people(recordings, PAIRS)
    folds = holdout_folds(recs)
    assert len(folds) == 4  # a, b, c, d
    for person, fold in zip("abcd", folds, strict=True):
        assert fold == [i for i, r in enumerate(recs) if person in r.participants]
    assert holdout_folds(recordings) == [[i] for i in range(len(recordings))]


def test_ridge_folds_pick_the_penalty_with_least_held_out_error():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(120, 4))
    y = x @ rng.normal(size=(4, 2)) + 0.8 * rng.normal(size=(120, 2))
    folds = [np.arange(120) % 3 == k for k in range(3)]
    chosen = RidgeMap.fit(x, y, folds=folds).alpha
    errors = []
    for a in GROUPED_GRID:
        total = 0.0
        for held in folds:
            ridge = RidgeMap.fit(x[~held], y[~held], alpha=a)
            total += float(np.sum((ridge.predict(x[held]) - y[held]) ** 2))
        errors.append(total)
    assert chosen == GROUPED_GRID[int(np.argmin(errors))]
    with pytest.raises(InteractionError, match="boolean masks"):
        RidgeMap.fit(x, y, folds=[np.ones(5, dtype=bool)])


def _independent_linear_part(model, recordings):
    """The blend's ridge map, refitted here on every recording over its own window.

    Returns a function: actor skeletons -> the ridge map's reactor postures (unscaled).
    """
    mapping = model.mapping
    window = model.metadata["blend"]["linear_history"]
    expected = mapping.history if model.config.net == "fnn" else RNN_LINEAR_HISTORY
    assert window == expected

    def windows(actor):
        return history_windows(model.actor_postures(actor), window)

    if model.config.mirror:  # the default: the map also learnt from the mirrored copies
        recordings = list(recordings) + [mirrored(r) for r in recordings]
    scaling = MinMaxScaling.fit(np.concatenate([windows(r.actor) for r in recordings]))
    x = [scaling.apply(windows(r.actor)) for r in recordings]
    y = [
        mapping.output_scaling.apply(
            model.reactor_space.project(model.reactor_features.encode(r.reactor))
        )
        for r in recordings
    ]
    ridge = RidgeMap.fit(np.concatenate(x), np.concatenate(y), model.metadata["ridge_alpha"])
    return lambda actor: mapping.output_scaling.invert(ridge.predict(scaling.apply(windows(actor))))


@pytest.mark.parametrize("net", ["fnn", "rnn"])
def test_blend_is_the_share_weighted_net_plus_the_ridge_map(recordings, net):
    model = fit_interaction_model(recordings, ModelConfig(net=net, epochs=20, seed=2))
    share = model.metadata["blend"]["net_share"]
    assert share in BLEND_GRID
    errors = model.metadata["blend"]["validation_mse"]
    assert errors["blend"] <= min(errors["net"], errors["linear"])
    linear_part = _independent_linear_part(model, recordings)
    weights = dict(model.mapping.weights)
    net_only = {
        k: v / share if k.startswith("output.") else v
        for k, v in weights.items()
        if not k.startswith("shortcut.")
    }
    actor = recordings[1].actor
    linear = linear_part(actor)
    if share > 0:
        plain = Mapping(
            net,
            model.mapping.history,
            model.mapping.input_scaling,
            model.mapping.output_scaling,
            net_only,
        )
        expected = share * plain.predict(model.actor_postures(actor)) + (1 - share) * linear
    else:
        expected = linear
    if model.mapping.response is not None:  # the response layer follows the blend
        expected = model.mapping.response.apply(expected, model.actor_postures(actor))
    np.testing.assert_allclose(model.predict_lowdim(actor), expected, atol=1e-9)
    # The live form (one posture at a time, the longer of the two windows kept) agrees.
    state = model.mapping.state()
    live = np.array([state.step(z) for z in model.actor_postures(actor)])
    np.testing.assert_allclose(live, model.predict_lowdim(actor), atol=1e-9)


def test_a_linear_window_survives_save_and_load(recordings, tmp_path):
    model = fit_interaction_model(recordings, ModelConfig(net="rnn", epochs=5, seed=3))
    assert model.mapping.linear_history == RNN_LINEAR_HISTORY and model.mapping.history == 2
    model.save(tmp_path / "m")
    loaded = load_model(tmp_path / "m")
    assert loaded.mapping.linear_history == RNN_LINEAR_HISTORY
    np.testing.assert_array_equal(
        loaded.mapping.linear_scaling.low, model.mapping.linear_scaling.low
    )
    actor = recordings[0].actor
    np.testing.assert_array_equal(loaded.predict_sequence(actor), model.predict_sequence(actor))
    same = fit_interaction_model(
        recordings, ModelConfig(net="rnn", epochs=5, seed=3, linear_history=2)
    )
    assert same.mapping.linear_history is None  # the net's own window: no second one
    with pytest.raises(InteractionError, match="linear_history must be >= 0"):
        ModelConfig(linear_history=-1)


def test_a_mapping_refuses_a_linear_window_without_its_parts():
    rng = np.random.default_rng(0)
    scaling = MinMaxScaling(-np.ones(6), np.ones(6))
    weights = {
        "hidden.weight": rng.normal(size=(3, 6)),
        "hidden.bias": np.zeros(3),
        "output.weight": rng.normal(size=(1, 3)),
        "output.bias": np.zeros(1),
        "shortcut.weight": np.zeros((1, 4 * 2)),
        "shortcut.bias": np.zeros(1),
    }
    out = MinMaxScaling(-np.ones(1), np.ones(1))
    with pytest.raises(InteractionError, match="needs its linear_scaling"):
        Mapping("fnn", 2, scaling, out, weights, linear_history=3)
    with pytest.raises(InteractionError, match="linear scaling has 6 columns"):
        Mapping("fnn", 2, scaling, out, weights, 3, scaling)
    with pytest.raises(InteractionError, match="without linear_history"):
        Mapping(
            "fnn", 2, scaling, out, {**weights, "shortcut.weight": np.zeros((1, 6))}, None, scaling
        )
    good = Mapping("fnn", 2, scaling, out, weights, 3, MinMaxScaling(-np.ones(8), np.ones(8)))
    z = rng.normal(size=(7, 2))
    state = good.state()
    np.testing.assert_allclose([state.step(p) for p in z], good.predict(z), atol=1e-12)


def test_an_untrained_net_gets_little_share_and_a_trained_one_most():
    # Random weights (0 epochs) predict nothing useful: the linear map takes over. On the
    # kicking set the linear map is poor (a kick's answer is not linear in the kick) and
    # the trained Elman net wins on validation, so it gets the larger share.
    kicks = sparring_set("kicking", heights=(0.5, 0.7, 0.9, 1.1), speeds=(1.0, 1.25))
    untrained = fit_interaction_model(kicks, ModelConfig(net="fnn", epochs=0, seed=4))
    trained = fit_interaction_model(kicks, ModelConfig(net="rnn", epochs=100, seed=0))
    assert untrained.metadata["blend"]["net_share"] <= 0.2
    blend = trained.metadata["blend"]["validation_mse"]
    assert blend["net"] < blend["linear"]
    assert trained.metadata["blend"]["net_share"] >= 0.5


def test_bad_penalty_and_validation_settings_are_named():
    with pytest.raises(InteractionError, match="ridge_penalty must be one of grouped, gcv"):
        ModelConfig(ridge_penalty="loo")
    with pytest.raises(InteractionError, match="validation must be one of participants"):
        ModelConfig(validation="frames")


def test_trainbr_blend_trains_on_the_net_its_share_was_chosen_for():
    kicks = sparring_set("kicking", heights=(0.5, 0.7, 0.9, 1.1), speeds=(1.0, 1.25))
    blended = fit_interaction_model(kicks, ModelConfig(net="rnn", epochs=20, seed=1))
    plain = fit_interaction_model(kicks, ModelConfig(net="rnn", epochs=20, seed=1, shortcut="none"))
    share = blended.metadata["blend"]["net_share"]
    assert share > 0 and blended.metadata["blend"]["chooser"]["epochs"] == 20
    assert blended.metadata["training"]["epochs"] == 20
    assert plain.metadata["validation_recordings"] == []
    # The kept net went on from the chooser's weights (40 epochs in all), so it is not the
    # plain net trained 20 epochs from the initial weights.
    mine, paper = blended.mapping.weights, plain.mapping.weights
    assert not np.allclose(mine["hidden.weight"], paper["hidden.weight"], atol=1e-6)


def test_a_trainbr_blend_holds_out_recordings_for_its_share_at_val_fraction_0():
    kicks = sparring_set("kicking", heights=(0.5, 0.7, 0.9, 1.1), speeds=(1.0, 1.25))
    model = fit_interaction_model(kicks, ModelConfig(net="rnn", epochs=5, val_fraction=0.0))
    held_out = model.metadata["validation_recordings"]
    assert 1 <= len(held_out) == round(BLEND_VAL_FRACTION * len(kicks))
    assert set(model.metadata["blend"]["validation_mse"]) == {"net", "linear", "blend"}
    # The FNN's trainlm stops on its validation part: 0 still means none there.
    fnn = fit_interaction_model(kicks, ModelConfig(net="fnn", epochs=5, val_fraction=0.0))
    assert fnn.metadata["validation_recordings"] == []


def test_a_trainbr_blend_shares_the_time_limit_between_its_two_runs():
    kicks = sparring_set("kicking", heights=(0.5, 0.7, 0.9, 1.1), speeds=(1.0, 1.25))
    # Long enough for the first run to train a net worth a share (a net of 0 epochs gets
    # none, and then there is no second run), far too short for 1000 epochs.
    model = fit_interaction_model(kicks, ModelConfig(net="rnn", time_limit=2.0, seed=1))
    assert model.metadata["blend"]["net_share"] > 0
    chooser = model.metadata["blend"]["chooser"]
    training = model.metadata["training"]
    assert chooser["stop_reason"] == "maximum time elapsed"
    assert training["stop_reason"] == "maximum time elapsed"
    assert chooser["epochs"] < 1000 and training["epochs"] < 1000
