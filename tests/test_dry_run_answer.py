"""The dry run's answer to the punch at a height it never trained on.

``launch/dry_run.toml`` trains the Elman net (trainbr blend) on synthetic punches at
1.1, 1.25, 1.55 and 1.7 m and replays one at 1.4 m. The model's answer, frame by frame
(the producer the streamer is handed, legs rebalanced), is compared with the recorded
defender retargeted to NAO as the run report does: RMS over the moving joints and the
frames [rad], over the RMS amplitude of the recorded response about its mean.

With ``val_fraction = 0`` the blend once had no held-out part, so its share was 1 and the
answer a bare net's, whose error hinged on the draw of its initial weights (seeds 0-2:
0.44, 0.89, 0.37 of the amplitude; 0.13 on the quick-start branch was a lucky draw).
Since the share is chosen on held-out recordings for the net that is kept: 0.14, 0.21,
0.17 (seeds 3-5: 0.23, 0.17, 0.17).
"""

from __future__ import annotations

import numpy as np
import pytest
from nao_duet.launch.config import load_config
from nao_duet.launch.pipeline import prepare_data, retargeter_for, train_model
from nao_duet.launch.report import LatencyRecorder

SEEDS = (0, 1)  # both failed on the old code (0.44, 0.89; seed 2: 0.37)
BOUND = 0.3
"""Largest error over the response's amplitude accepted for any seed (the bare nets
landed at 0.37-0.89, the blend at 0.14-0.23)."""


def _answer_error(seed: int) -> float:
    config = load_config("launch/dry_run.toml", [f"run.seed={seed}", "report.animation=false"])
    data = prepare_data(config)
    trained = train_model(config, data)
    producer = trained.producer_factory()
    latency = LatencyRecorder()
    answer = np.array([producer(frame, latency) for frame in data.replay])
    truth = retargeter_for(config).retarget(data.replay_reactor, continuous=False).angles
    moving = np.ptp(truth, axis=0) > 1e-3
    error = np.sqrt(np.mean((answer[:, moving] - truth[:, moving]) ** 2))
    amplitude = np.sqrt(np.mean((truth[:, moving] - truth[:, moving].mean(0)) ** 2))
    assert amplitude > 0.2  # the block is a real movement [rad]
    return float(error / amplitude)


@pytest.mark.slow
def test_the_dry_runs_unseen_punch_is_answered_whatever_the_seed():
    ratios = [_answer_error(seed) for seed in SEEDS]
    assert max(ratios) < BOUND, ratios
