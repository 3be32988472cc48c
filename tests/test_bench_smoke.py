"""The benchmarks run and print the figures they promise (tiny runs; timings not judged).

Each script in ``bench/`` is run as a user runs it, in a subprocess, with few calls or
epochs. The tests check that it exits 0, prints one JSON document with its keys, and
that the figures are sane: errors in a plausible range, costs positive, and no
violation recorded by the simulated NAO. How fast anything is stays the benchmarks'
business: these machines are too noisy for a test to judge it.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys

import pytest

from tests.conftest import REPO, require_resource


def _run(script: str, *args: str, timeout: float = 300.0) -> dict:
    done = subprocess.run(
        [sys.executable, str(REPO / "bench" / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def _positive(value: float) -> bool:
    return math.isfinite(value) and value > 0


@pytest.mark.slow
def test_the_responsiveness_benchmark_pools_held_out_people_with_intervals(shared_data):
    report = _run("responsive.py", "--quick", "--time-limit", "3", "--data", str(shared_data))
    case = report["cases"]["sbu/punching"]
    names = ("default", "default_without_layer", "mean_pose", "time_mean", "linear")
    for name in names:
        row = case[name]
        assert 100.0 < row["mpjpe_mm"] < 250.0, name
        low, high = row["mpjpe_ci95_mm"]
        assert low <= row["mpjpe_mm"] <= high, name
        assert row["recordings"] > 0 and row["lowdim_err"] > 0, name
    assert case["mean_pose"]["amplitude"] < 1e-9  # a static answer does not move
    # The layer makes the same fit's answer move more (its whole job).
    assert case["default"]["amplitude"] > case["default_without_layer"]["amplitude"]
    assert case["best_baseline_mm"] == min(case[n]["mpjpe_mm"] for n in names[2:])
    assert set(case["default"]["targets"]) == {
        "speed_corr>=0.3",
        "amplitude_0.7_to_1.3",
        "mpjpe<=1.03_best_baseline",
    }


@pytest.mark.slow
def test_the_interaction_benchmark_reports_every_model_and_baseline(shared_data):
    report = _run("interaction.py", "--quick", "--time-limit", "2", "--data", str(shared_data))
    case = report["cases"]["sbu/punching"]
    assert case["split"] == "participant s07 held out"
    models = ("fnn_lm", "rnn_br", "fnn_adam_equal_time", "rnn_adam_equal_time")
    baselines = ("linear", "mean_pose", "time_mean")
    for name in (*models, *baselines):
        assert 100.0 < case["mpjpe_mm"][name] < 250.0, name
    # The PCA floor is below every prediction: the true posture, projected and back.
    assert case["mpjpe_mm"]["pca_floor"] < min(case["mpjpe_mm"][n] for n in baselines)
    assert case["best_baseline_mm"] == min(case["mpjpe_mm"][n] for n in baselines)
    # Responsiveness of every answer; the mean pose never moves, a person always does.
    for name in (*models[:2], *baselines, "other_response"):
        moves = case["responsiveness"][name]
        assert moves["amplitude"] >= 0 and -1 <= moves["speed_corr"] <= 1, name
    assert case["responsiveness"]["mean_pose"]["amplitude"] < 1e-6
    assert case["responsiveness"]["mean_pose"]["delay_s"] is None
    assert case["responsiveness"]["other_response"]["amplitude"] > 0.3
    assert case["labels"]["fnn_lm"].startswith("fnn k=10")
    for name in ("fnn_lm", "rnn_br", "fnn_adam", "rnn_adam"):
        assert _positive(case["train_seconds"][name]), name
    for net in ("fnn", "rnn"):
        cost = case["responder"][net]
        assert _positive(cost["median_us"]) and cost["p99_us"] >= cost["median_us"]
        assert cost["frames"] > 100
    for net in ("fnn_lm", "rnn_br"):
        boot = case["vs_best_baseline_bootstrap"][net]
        low, high = boot["ci95_mm"]
        assert low <= boot["difference_mm"] <= high
        assert boot["recordings"] == case["test_recordings"]


def test_the_safety_chain_benchmark_times_smooth_motion_and_the_table_edges():
    report = _run("safety.py", "--calls", "200", "--rounds", "1")
    for workload in ("smooth", "edges"):
        figures = report[workload]
        assert figures["calls"] == 200
        assert _positive(figures["median_us"])
        assert figures["median_us"] <= figures["p99_us"] <= figures["max_us"]


def _require_qi() -> None:
    require_resource(importlib.util.find_spec("qi") is not None, "needs the qi library (PyPI qi)")


@pytest.mark.slow
def test_the_rpc_benchmark_compares_with_qi_and_the_mock_records_no_violation():
    _require_qi()
    report = _run("rpc.py", "--calls", "100", "--rounds", "1")
    assert report["violations_recorded_by_mock"] == 0
    for method in ("getAngles", "setAngles"):
        assert _positive(report[method]["ratio_ours_over_qi"]["p50"])


@pytest.mark.slow
def test_the_shim_benchmark_measures_its_hop_and_changes_no_command():
    _require_qi()
    report = _run("shim.py", "--calls", "100", "--block", "50")
    assert report["shim_clamps"] == {} and report["direct_violations"] == 0
    for method in ("getAngles", "setAngles"):
        for path in ("direct", "shim", "qi_direct"):
            figures = report["results"][method][path]
            assert figures["calls"] == 100 and _positive(figures["p50_us"])


def test_the_balance_stage_benchmark_reports_every_workload():
    report = _run("guard.py", "--requests", "30", "--rounds", "1")
    assert report["bench"] == "guard"
    for kind in ("arms", "near", "legs", "random"):
        figures = report["workloads"][kind]
        for key in ("chain_median_ms", "chain_p99_ms", "with_stage_median_ms", "with_stage_p99_ms"):
            assert _positive(figures[key]), (kind, key)
        assert figures["with_stage_p99_ms"] >= figures["with_stage_median_ms"]


def test_the_physics_benchmark_times_both_bodies_and_the_robot_stands():
    require_resource(
        importlib.util.find_spec("mujoco") is not None, "needs MuJoCo (pip install mujoco)"
    )
    report = _run("physics.py", "--runs", "1", "--seconds", "1")
    for body in ("physics", "kinematic"):
        figures = report[body]
        assert figures["runs"] == 1 and figures["cycles"] == round(1 / report["cycle_s"])
        assert _positive(figures["rtf_median"]) and _positive(figures["rtf_cpu_median"])
        assert figures["cycle_us_median"] <= figures["cycle_us_p99"]
    assert _positive(report["physics_over_kinematic_cycle_cost"])
    record = report["physics_record"]
    assert record["fall"] is None and record["self_contacts"] == {}
    assert record["simulated_s"] == pytest.approx(1.0, abs=0.02)


def test_the_speed_ceiling_benchmark_bounds_what_an_answer_can_time(shared_data):
    report = _run("speed_ceiling.py", "--cases", "sbu/kicking", "--data", str(shared_data))
    case = report["sbu/kicking"]
    smooth = [case[f"smooth_self_sigma_{s}"] for s in (1, 2, 3, 5)]
    assert all(0.0 < v <= 1.0 for v in smooth)
    assert smooth == sorted(smooth, reverse=True)  # more smoothing keeps less of the curve
    predictors = [v for k, v in case.items() if k.startswith(("ridge_", "progress_"))]
    assert all(-1.0 <= v <= 1.0 for v in predictors)
    assert case["best_causal_predictor"] == max(predictors)
    untimed = case["untimed_motion"]
    assert untimed[0]["gain"] == 0.0 and untimed[0]["amplitude"] < 1e-9  # the mean pose
    assert math.isclose(untimed[0]["mpjpe_vs_mean_pose"], 1.0)
    # Untimed movement moves more and costs more as its gain grows.
    assert [u["amplitude"] for u in untimed] == sorted(u["amplitude"] for u in untimed)
    assert [u["mpjpe_mm"] for u in untimed] == sorted(u["mpjpe_mm"] for u in untimed)


def test_the_speed_ceiling_benchmark_names_a_missing_data_folder(tmp_path):
    done = subprocess.run(
        [sys.executable, str(REPO / "bench" / "speed_ceiling.py"), "--data", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert done.returncode == 2
    assert "MANIFEST.tsv" in json.loads(done.stdout)["error"]


def test_the_answer_nets_benchmark_scores_each_candidate_against_its_baselines(shared_data):
    report = _run("answer_nets.py", "--quick", "--data", str(shared_data))
    case = report["cases"]["sbu/punching"]["seed_0"]
    assert case["mean_pose"]["amplitude"] < 1e-9 and case["mean_pose"]["speed_corr"] == 0.0
    best = min(case["mean_pose"]["mpjpe_mm"], case["time_mean"]["mpjpe_mm"])
    assert case["best_baseline_mm"] == best
    for name in ("net_mse", "net_speed_loss_1", "net_speed_loss_5", "mdn_mode"):
        row = case[name]
        assert math.isclose(row["mpjpe_vs_best_baseline"], row["mpjpe_mm"] / best)
        assert row["mpjpe_ci95_mm"][0] <= row["mpjpe_mm"] <= row["mpjpe_ci95_mm"][1]
        assert 0.0 < row["amplitude"] < 3.0  # a net's answer moves; the mean pose's does not
        assert -1.0 <= row["speed_corr"] <= 1.0
        assert row["targets"]["mpjpe<=1.03_best_baseline"] == (row["mpjpe_mm"] <= 1.03 * best)
