"""Issue 17's bar on recorded data, judged by the physics-backed simulated NAO's own record.

The dry run's configuration, trained on ``../shared/data`` (SBU and K3HI, punching and
kicking; the package's default posture-space variance for recorded data), answers a
held-out recorded attack in robot and character mode (seed 0; seed 1 for character mode's
kicks), streamed through
the whole safety chain (the balance and self-collision stage on, as by default) to a
physics-backed NAO in another process. Each run must leave a record with no fall, the
centre of pressure at least 10 mm inside the sole outline at every instant, no lift-off,
slip of at most 1 mm, no self-contact and no torque saturation longer than one cycle,
while the answer moves (a frozen robot would pass the rest).

Quicker than a user's run, the same chain: 12 recordings per data set, 20 epochs. At 16
recordings and 30 epochs with the stage's ZMP margin at 25 mm, 4 of these 16 runs missed
the bar (the CoP came within 0.0-9.3 mm of the sole outline); at its default of 35 mm all
16 met it (the CoP 24.7 mm inside at the least; docs/results-balance.md).
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from nao_duet.launch.config import LAUNCH_DIR, load_config
from nao_duet.launch.pipeline import run_launch
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.telemetry import read_telemetry

from tests.conftest import require_resource

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RUNS = [
    (dataset, interaction, mode, seed)
    for dataset in ("sbu", "k3hi")
    for interaction in ("punching", "kicking")
    for mode in ("robot", "character")
    # One seed a run, the second in character mode's kicks, to keep CI under 20 minutes
    # (the bench runs every case under both: bench/guard_physics.py --runs all --seeds 0,1).
    for seed in ((1,) if (mode, interaction) == ("character", "kicking") else (0,))
]
QUICK = [
    "model.variance=0.9",
    "model.epochs=20",
    "data.max_recordings=12",
    "run.duration_s=8",
    "report.animation=false",
    "robot.physics=on",
]


@pytest.mark.parametrize(("dataset", "interaction", "mode", "seed"), RUNS)
def test_recorded_attacks_leave_the_physics_nao_standing(
    tmp_path, shared_data, dataset, interaction, mode, seed
):
    require_resource(importlib.util.find_spec("mujoco") is not None, "needs mujoco")
    from nao_duet.robot.mock.physics_record import unmet_standing_criteria

    config = load_config(
        LAUNCH_DIR / "dry_run.toml",
        QUICK
        + [
            f"data.dataset={shared_data}",
            f'data.datasets=["{dataset}"]',
            f"data.interaction={interaction}",
            f"run.mode={mode}",
            f"run.seed={seed}",
        ],
    )
    report = run_launch(config, out_dir=tmp_path / "out", log=lambda _: None).as_dict()
    physics = report["robot"]["physics"]
    assert physics["model"] == "physics"
    unmet = unmet_standing_criteria(physics)
    assert unmet == [], (unmet, physics["cop"], physics["feet"], physics["saturation"])
    assert report["passed"], report["failures"]
    assert report["robot"]["violations"] == 0
    # It answered, not froze: an arm joint's commands swept more than 0.2 rad.
    sent = read_telemetry(report["artefacts"]["telemetry"]).sent()
    arms = [NAO_V6.index(n) for n in NAO_V6.expand(["LArm", "RArm"]) if not n.endswith("Hand")]
    assert np.ptp(sent[:, arms], axis=0).max() > 0.2
