"""``nao-duet train --paper``: exactly the paper's models, and refusals of what would
change them."""

from __future__ import annotations

import pytest
from nao_duet.interaction.exceptions import InteractionError
from nao_duet.interaction.model import load_model, paper_config
from nao_duet.launch.cli import main


def _train(tmp_path, name, *extra):
    out = tmp_path / name
    argv = ["train", "--synthetic", "--out", str(out), "--quiet", "--paper", *extra]
    return main(argv), out


@pytest.mark.parametrize(
    ("net", "interaction", "history", "trainer"),
    [("fnn", "punching", 10, "lm"), ("fnn", "kicking", 5, "lm"), ("rnn", "punching", 2, "br")],
)
def test_the_paper_model_of_each_net(tmp_path, capsys, net, interaction, history, trainer):
    # The time limit is only a guard here (the synthetic set trains in seconds).
    code, out = _train(
        tmp_path, net, "--model", net, "--interaction", interaction, "--time-limit", "4"
    )
    assert code == 0
    assert "shortcut none (the paper model)" in capsys.readouterr().out
    model = load_model(out)
    assert model.mapping.kind == net and model.mapping.history == history
    assert model.metadata["trainer"] == trainer
    assert not model.mapping.has_shortcut and model.metadata["blend"] is None
    assert model.config.mirror is False and model.metadata["mirrored"] is False
    assert model.actor_space.dim == model.reactor_space.dim == 4
    assert model.config.hidden == 10 and model.config.epochs == 1000  # MATLAB's limit


def test_paper_components_from_two_to_four(tmp_path):
    code, out = _train(
        tmp_path, "two", "--model", "fnn", "--interaction", "kicking", "--components", "2"
    )
    assert code == 0
    assert load_model(out).actor_space.dim == 2


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--shortcut", "blend"], "drop --shortcut"),
        (["--mirror"], "drop --mirror/--no-mirror"),
        (["--epochs", "5"], "drop --epochs"),
        (["--history", "3"], "drop --history"),
        (["--trainer", "adam"], "drop --trainer"),
        (["--components", "6"], "2 to 4 axes, got 6"),
    ],
)
def test_options_that_change_the_paper_model_are_refused(tmp_path, capsys, extra, message):
    code, _ = _train(tmp_path, "x", "--model", "fnn", "--interaction", "punching", *extra)
    assert code == 2
    assert message in capsys.readouterr().err


def test_saying_what_the_paper_model_has_anyway_is_no_conflict(tmp_path):
    code, out = _train(
        tmp_path,
        "same",
        "--model",
        "rnn",
        "--interaction",
        "punching",
        "--no-mirror",
        "--shortcut",
        "none",
        "--trainer",
        "br",
        "--time-limit",
        "3",  # a guard only: what is checked is that the options are taken
    )
    assert code == 0 and load_model(out).config.mirror is False


def test_paper_config_fixes_the_model():
    config = paper_config("rnn", components=3, seed=4)
    assert (config.shortcut, config.mirror, config.actor_components) == ("none", False, 3)
    assert config.reactor_components == 3 and config.seed == 4
    with pytest.raises(InteractionError, match="fixes mirror, shortcut"):
        paper_config("fnn", shortcut="blend", mirror=True)
    with pytest.raises(InteractionError, match="2 to 4 axes"):
        paper_config("fnn", components=1)
