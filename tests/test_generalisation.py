"""The paper's generalisation test on clean synthetic data.

Train on strikes at some heights, test on a height in between (never seen): the
defender's response there must be within 20 % of the response's amplitude, and the
recurrent net must be no worse than the feed-forward one (as the paper found). The models
are the defaults of ``nao-duet train`` (blend and response layer), only the epochs
capped.

Response amplitude: the peak, over the exchange, of the defender's mean per-joint
displacement from its rest posture (first frame), in the body frame. Response error:
the mean per-joint position error over every frame (MPJPE), in the body frame.

A small net's result depends on its initial weights (one kicking FNN of five lands at
24 % where the others are at 10-13 %), so each net is trained from five seeds and the
medians are compared. Measured (median of seeds 0-4, error over amplitude): punching FNN
0.106, RNN 0.093 (0.88 of it); kicking FNN 0.132, RNN 0.109 (0.83; per seed the RNN
0.095-0.114 but for seed 3 at 0.465, the FNN spreads over 0.08-0.16: the Elman net's
seed 3 was at 0.082 before its blend trained the chooser's net on instead of retraining
it from the initial weights, which the dry run needed). The RNN's edge comes from its
memory: its linear part keeps 0.5 s of the attack (``RNN_LINEAR_HISTORY``), so the
block's height is still known while it comes down after the strike; with the FNN's
window (5 postures for kicks) the RNN was at 0.184 against the FNN's 0.164 on kicking
(three seeds).
"""

from __future__ import annotations

import numpy as np
import pytest
from nao_duet.interaction.bodyframe import to_body_frame
from nao_duet.interaction.model import ModelConfig, fit_interaction_model
from nao_duet.interaction.synthetic import sparring_set

SEEDS = 5

CASES = {
    "punching": ((1.1, 1.25, 1.55, 1.7), 1.4),
    "kicking": ((0.5, 0.7, 1.1), 0.9),
}


def _error_and_amplitude(model, recordings):
    errors, amplitudes = [], []
    for r in recordings:
        truth = to_body_frame(r.reactor)
        errors.append(np.linalg.norm(model.predict_sequence(r.actor) - truth, axis=-1).mean())
        amplitudes.append(np.linalg.norm(truth - truth[:1], axis=-1).mean(axis=1).max())
    return float(np.mean(errors)), float(np.mean(amplitudes))


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(CASES))
def test_unseen_height_is_answered_within_20_percent(kind):
    train_heights, test_height = CASES[kind]
    train = sparring_set(kind, train_heights)
    test = sparring_set(kind, (test_height,))
    ratios: dict[str, list[float]] = {"fnn": [], "rnn": []}
    for net in ratios:
        for seed in range(SEEDS):
            model = fit_interaction_model(train, ModelConfig(net=net, epochs=200, seed=seed))
            error, amplitude = _error_and_amplitude(model, test)
            assert amplitude > 0.05  # the block is a real movement (metres)
            ratios[net].append(error / amplitude)
    fnn, rnn = float(np.median(ratios["fnn"])), float(np.median(ratios["rnn"]))
    assert fnn < 0.2, ratios
    assert rnn < 0.2, ratios
    assert rnn <= fnn, ratios
