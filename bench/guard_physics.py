"""End-to-end figures of the balance and self-collision stage on the physics-backed NAO.

For each run type (the dry run, the safety test, robot and character mode on a real
dataset) this starts ``mock-robot --physics`` in another process, runs ``nao-duet run``
against it (the stage on, and, with ``--compare``, off), then reads the simulated NAO's
own record (``MockRobot.getPhysics``) and prints JSON: falls, the centre of pressure's
least margin to the sole outline and to the FSR polygon, foot lift-off and slip,
self-contacts, torque saturation, and the stage's interventions from the run's report.

Usage: ``python bench/guard_physics.py [--data ../shared/data] [--runs dry,safety,...|all]
[--seeds 0,1,2] [--compare] [--duration 8] [--set KEY=VALUE ...]``. Runs are kept short
(``run.duration_s``). ``all`` is the dry run, the safety test, and SBU and K3HI punching
and kicking in robot and character mode; the summary counts the runs that meet issue 17's
bar (:func:`~nao_duet.robot.mock.physics_record.unmet_standing_criteria`).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

RUNS = {
    "dry": ("dry_run.toml", []),
    "safety": ("safety_test.toml", []),
}
for _data in ("sbu", "k3hi"):
    for _short, _interaction in (("punch", "punching"), ("kick", "kicking")):
        for _mode in ("robot", "character"):
            RUNS[f"{_data}_{_short}_{_mode}"] = (
                "dry_run.toml",
                [
                    f'data.datasets=["{_data}"]',
                    f"data.interaction={_interaction}",
                    f"run.mode={_mode}",
                ],
            )
"""Run type -> (launch config, overrides). The dataset runs train on ../shared/data."""


def _physics_figures(summary: dict) -> dict:
    cop = summary["cop"]
    feet = summary["feet"]
    return {
        "fell": bool(summary["fall"]),
        "fall": summary["fall"],
        "simulated_s": summary["simulated_s"],
        "min_cop_margin_sole_mm": None
        if cop["min_margin_sole"] is None
        else 1e3 * cop["min_margin_sole"]["m"],
        "min_cop_margin_fsr_mm": None
        if cop["min_margin_fsr"] is None
        else 1e3 * cop["min_margin_fsr"]["m"],
        "lift_off_episodes": sum(f["lifted"]["episodes"] for f in feet.values()),
        "max_lift_mm": max(1e3 * f["max_lift_m"] for f in feet.values()),
        "max_slip_mm": max(1e3 * f["slip_m"] for f in feet.values()),
        "self_contacts": {p: c["episodes"] for p, c in summary["self_contacts"].items()},
        "saturation_longest_s": max(
            (s["longest_s"] for s in summary["saturation"].values()), default=0.0
        ),
        "saturated_joints": sorted(summary["saturation"]),
    }


def run_one(
    name: str,
    guard: bool,
    data: str | None,
    duration: float,
    seed: int,
    keep: str = "",
    extra: tuple[str, ...] = (),
) -> dict:
    """One run on a fresh physics NAO; its physics record and the report's figures."""
    from nao_duet.robot import Session
    from nao_duet.robot.mock.server import spawn_mock_process

    config, sets = RUNS[name]
    with tempfile.TemporaryDirectory(prefix="guard-physics-") as tmp:
        label = f"{name}-seed{seed}-{'guard' if guard else 'noguard'}"
        out = Path(keep) / label if keep else Path(tmp) / "out"
        with spawn_mock_process(physics=True, log_dir=tmp, timeout=120.0) as mock:
            cmd = [
                sys.executable,
                "-m",
                "nao_duet.launch.cli",
                "run",
                str(REPO / "launch" / config),
            ]
            cmd += ["--out", str(out)]
            overrides = ["robot.target=url", f"robot.url={mock.url}", f"run.seed={seed}"]
            overrides += [f"streamer.balance_guard={'true' if guard else 'false'}"]
            overrides += ["report.animation=false"]
            if duration > 0:
                overrides.append(f"run.duration_s={duration}")
            if name not in ("dry", "safety"):
                overrides.append(f"data.dataset={data}")
            for item in overrides + sets + list(extra):
                cmd += ["--set", item]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
            session = Session(timeout=5.0)
            session.connect(mock.url, timeout=5.0)
            summary = session.service("MockRobot").getPhysics()
            session.close()
        report_path = out / "report.json"
        report = json.loads(report_path.read_text()) if report_path.exists() else {}
    clamps = report.get("clamps", {}).get("by_reason", {})
    stage = {k: v for k, v in clamps.items() if k in _STAGE_REASONS}
    from nao_duet.robot.mock.physics_record import unmet_standing_criteria

    return {
        "run": name,
        "guard": guard,
        "unmet_standing_criteria": unmet_standing_criteria(summary),
        "exit_code": proc.returncode,
        "passed": report.get("passed"),
        "failures": report.get("failures"),
        "stderr_tail": proc.stderr.strip().splitlines()[-3:] if proc.returncode else [],
        "physics": _physics_figures(summary),
        "stage_interventions": stage,
        "commands": report.get("rate", {}).get("ticks"),
    }


DATA_SETS = ["model.variance=0.9"]
"""Overrides of the dataset runs by default."""

_STAGE_REASONS = ("feet", "balance_static", "balance_dynamic", "self_collision")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    parser.add_argument(
        "--runs", default="dry,safety", help=f"comma-separated, or all: {', '.join(RUNS)}"
    )
    parser.add_argument("--compare", action="store_true", help="also run with the stage off")
    parser.add_argument("--off-only", action="store_true", help="only with the stage off")
    parser.add_argument("--duration", type=float, default=8.0, help="run.duration_s [s]")
    parser.add_argument("--seeds", default="0", help="comma-separated run.seed values")
    parser.add_argument("--keep", default="", help="keep each run's output folder under this")
    parser.add_argument("--set", action="append", default=[], help="more run overrides")
    parser.add_argument(
        "--data-set",
        action="append",
        default=None,
        help="overrides of the dataset runs only (default: model.variance=0.9, the package's"
        " default for recorded data; dry_run.toml keeps 0.99 for its clean synthetic set)",
    )
    args = parser.parse_args()
    names = list(RUNS) if args.runs == "all" else args.runs.split(",")
    unknown = [n for n in names if n not in RUNS]
    if unknown:
        parser.error(f"--runs: unknown run type(s) {', '.join(unknown)}; known: {', '.join(RUNS)}")
    seeds = [int(x) for x in args.seeds.split(",")]
    results = []
    for name in names:
        for seed in seeds:
            modes = (False,) if args.off_only else (True, False) if args.compare else (True,)
            for guard in modes:
                extra = list(args.set)
                if name not in ("dry", "safety"):
                    extra += DATA_SETS if args.data_set is None else args.data_set
                results.append(
                    run_one(name, guard, args.data, args.duration, seed, args.keep, tuple(extra))
                )
                results[-1]["seed"] = seed
                print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    print(
        json.dumps(
            {"bench": "guard_physics", "summary": summarise(results), "results": results},
            indent=1,
        )
    )


def summarise(results: list[dict]) -> dict:
    """Per stage setting: how many runs met issue 17's bar, and the worst figures."""
    out = {}
    for guard in (True, False):
        rows = [r for r in results if r["guard"] is guard]
        if not rows:
            continue
        ph = [r["physics"] for r in rows]
        cop = [p["min_cop_margin_sole_mm"] for p in ph if p["min_cop_margin_sole_mm"] is not None]
        out["stage_on" if guard else "stage_off"] = {
            "runs": len(rows),
            "met_the_bar": sum(not r["unmet_standing_criteria"] for r in rows),
            "falls": sum(p["fell"] for p in ph),
            "min_cop_margin_sole_mm": min(cop, default=None),
            "lift_off_episodes": sum(p["lift_off_episodes"] for p in ph),
            "max_slip_mm": max(p["max_slip_mm"] for p in ph),
            "self_contact_runs": sum(bool(p["self_contacts"]) for p in ph),
            "saturation_longest_s": max(p["saturation_longest_s"] for p in ph),
            "unmet": {
                f"{r['run']}/seed{r['seed']}": r["unmet_standing_criteria"]
                for r in rows
                if r["unmet_standing_criteria"]
            },
        }
    return out


if __name__ == "__main__":
    main()
