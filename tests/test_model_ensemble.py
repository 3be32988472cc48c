"""ModelConfig.mirror_ensemble: one net trained with the mirrored copies and one without,
averaged, stored as one net of twice the hidden units."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from interaction import InteractionError, ModelConfig, fit_interaction_model
from interaction.augment import mirrored
from interaction.evaluate import ModelPredictor, score_predictor
from interaction.mapping import Mapping
from interaction.model import load_model, save_model
from interaction.synthetic import sparring_recording, sparring_set

TRAIN = sparring_set("punching", heights=(1.1, 1.4, 1.7), speeds=(0.8, 1.2))
BASE = ModelConfig(actor_components=4, reactor_components=4, epochs=25)


def _member_b(ensemble: Mapping, member_a: Mapping) -> Mapping:
    """The second member, recovered from the ensemble and the first (mean = (a + b) / 2)."""
    h = member_a.hidden
    w, a = ensemble.weights, member_a.weights
    b = {
        "hidden.weight": w["hidden.weight"][h:],
        "hidden.bias": w["hidden.bias"][h:],
        "output.weight": 2 * w["output.weight"][:, h:],
        "output.bias": 2 * w["output.bias"] - a["output.bias"],
        "shortcut.weight": 2 * w["shortcut.weight"] - a["shortcut.weight"],
        "shortcut.bias": 2 * w["shortcut.bias"] - a["shortcut.bias"],
    }
    if ensemble.kind == "rnn":
        b["recurrent.weight"] = w["recurrent.weight"][h:, h:]
    return replace(ensemble, weights=b)


@pytest.mark.parametrize("net", ["fnn", "rnn"])
def test_the_ensemble_is_the_mirrored_net_and_a_plain_one_averaged(net):
    cfg = replace(BASE, net=net)
    single = fit_interaction_model(TRAIN, cfg)
    both = fit_interaction_model(TRAIN, replace(cfg, mirror_ensemble=True))
    a, e = single.mapping, both.mapping
    h = a.hidden
    assert e.hidden == 2 * h == 2 * cfg.hidden
    # The first member is exactly the net mirroring alone trains (same spaces, scalings,
    # seed and budget: no time limit here).
    np.testing.assert_array_equal(e.weights["hidden.weight"][:h], a.weights["hidden.weight"])
    np.testing.assert_allclose(2 * e.weights["output.weight"][:, :h], a.weights["output.weight"])
    if net == "rnn":
        np.testing.assert_array_equal(
            e.weights["recurrent.weight"][:h, :h], a.weights["recurrent.weight"]
        )
        # Each member's units feed back only to themselves.
        assert not np.any(e.weights["recurrent.weight"][:h, h:])
        assert not np.any(e.weights["recurrent.weight"][h:, :h])
    b = _member_b(e, a)
    assert not np.allclose(b.weights["hidden.weight"], a.weights["hidden.weight"])
    z = both.actor_postures(TRAIN[0].actor)
    np.testing.assert_allclose(e.predict(z), (a.predict(z) + b.predict(z)) / 2, atol=1e-10)
    # The live path (folded scalings, one frame at a time) gives the same answers.
    state = e.state()
    live = np.array([state.step(frame) for frame in z])
    np.testing.assert_allclose(live, e.predict(z), atol=1e-9)
    members = both.metadata["members"]
    assert [m["trained_on"] for m in members] == ["recordings and mirrors", "recordings"]
    assert both.metadata["blend"] == single.metadata["blend"]


def test_the_plain_member_never_saw_the_other_side_and_the_mean_is_no_worse_than_both():
    train = sparring_set("punching")  # every attack thrown with the right hand
    other_side = [mirrored(sparring_recording(h, 1.0)) for h in (1.15, 1.45)]
    cfg = replace(BASE, net="fnn", epochs=40)
    single = fit_interaction_model(train, cfg)
    both = fit_interaction_model(train, replace(cfg, mirror_ensemble=True))
    plain = replace(both, mapping=_member_b(both.mapping, single.mapping))

    def error(model):
        return score_predictor(ModelPredictor(model), other_side)["mpjpe_mm"]

    mirrored_net, plain_net, mean = error(single), error(plain), error(both)
    assert mirrored_net < 0.5 * plain_net  # the second member really is the plain net
    # Position features: the mean's error is at most the members' mean error.
    assert mean <= (mirrored_net + plain_net) / 2 + 1e-9


def test_the_option_needs_mirroring_is_saved_and_older_files_have_one_net(tmp_path):
    with pytest.raises(InteractionError, match="mirror_ensemble needs mirror"):
        ModelConfig(mirror=False, mirror_ensemble=True)
    model = fit_interaction_model(TRAIN, replace(BASE, epochs=3, mirror_ensemble=True))
    save_model(model, tmp_path / "m")
    loaded = load_model(tmp_path / "m")
    assert loaded.config.mirror_ensemble is True
    assert loaded.mapping.hidden == 2 * BASE.hidden
    actor = TRAIN[0].actor
    np.testing.assert_allclose(loaded.predict_sequence(actor), model.predict_sequence(actor))
    saved = model.config.to_json()
    del saved["mirror_ensemble"]
    assert ModelConfig.from_json(saved).mirror_ensemble is False
