"""Does the default model respond? Candidates side by side on people never seen.

SBU: every participant held out in turn (every recording with that person); K3HI (no
participant ids): 5 folds of its recordings, by source name. Every held-out answer is
pooled over the folds, per case (``sbu/punching``, ...), and scored as ``evaluate``
scores one split: MPJPE [mm] (reactor in its body frame), the low-dimensional error (in
the candidate's reactor posture space, posture units), and the responsiveness figures of
:mod:`nao_duet.interaction.responsiveness` (amplitude, speed correlation, response delay
[s] against the attacker, the recorded reactor's delay beside it), each with a 95 %
interval from a bootstrap over the held-out recordings. The baselines (mean pose, time
mean, ridge map on the paper's window) are fitted on the same training folds; the
targets of issue 19 are checked on the pooled figures: speed correlation >= 0.3,
amplitude in [0.7, 1.3], MPJPE <= 1.03 x the best baseline.

Candidates (``--candidates``): ``default`` (``ModelConfig()``: the FNN blend with its
response layer, whose kind the validation part chooses), ``default_rnn``,
``progress_template`` / ``timed_path`` (the default with that response kind only,
``ModelConfig.response_kind``), ``least_error`` (no response layer: the blend as it
was), ``delay_chosen`` (the default with its template's reaction delay chosen in 0-0.4 s
with the layer's gains, ``ModelConfig.reaction_delay``), ``amplitude_first`` (the
response layer asked for 0.7 whatever the error costs), ``paper_fnn`` / ``paper_rnn``
(:func:`~nao_duet.interaction.model.paper_config`). Each candidate with a response
layer is also scored without it (``<name>_without_layer``: the same fit, the mapping's
answer as it is).

Prints one JSON document. ``--quick``: one case, two folds, few epochs (smoke runs).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from dataclasses import replace

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nao_duet.interaction.baselines import LinearBaseline  # noqa: E402
from nao_duet.interaction.datasets import load_dataset  # noqa: E402
from nao_duet.interaction.evaluate import (  # noqa: E402
    MeanPoseBaseline,
    ModelPredictor,
    TimeMeanBaseline,
    lowdim_errors,
    per_frame_mpjpe_mm,
    predict_recording,
    predicted_postures,
    reactor_postures,
    unturned_postures,
)
from nao_duet.interaction.model import (  # noqa: E402
    ModelConfig,
    fit_interaction_model,
    paper_config,
)
from nao_duet.interaction.responsiveness import bootstrap, figures, recording_terms  # noqa: E402

DEFAULT_DATA = REPO / ".." / "shared" / "data"
CASES = ("sbu/punching", "sbu/kicking", "k3hi/punching", "k3hi/kicking")
BASELINES = ("mean_pose", "time_mean", "linear")
DRAWS = 2000


def candidates(time_limit: float, epochs: int | None) -> dict[str, ModelConfig]:
    """Every candidate's configuration (see the module docstring)."""
    base = ModelConfig(time_limit=time_limit, epochs=epochs)
    return {
        "default": base,
        "default_rnn": replace(base, net="rnn"),
        "delay_chosen": replace(base, reaction_delay=0.4),
        "progress_template": replace(base, response_kind="progress"),
        "timed_path": replace(base, response_kind="timed"),
        "least_error": replace(base, min_amplitude=0.0, smoothing=0.0),
        "amplitude_first": replace(base, error_budget=1.0),
        "paper_fnn": paper_config("fnn", time_limit=time_limit),
        "paper_rnn": paper_config("rnn", time_limit=time_limit),
    }


def folds(recordings, limit=None):
    """(name, train, test) per held-out participant, or 5 folds of sources without ids."""
    out = []
    if all(r.participants for r in recordings):
        for p in sorted({p for r in recordings for p in r.participants}):
            test = [r for r in recordings if p in r.participants]
            train = [r for r in recordings if p not in r.participants]
            if test and train:
                out.append((p, train, test))
    else:
        order = sorted(recordings, key=lambda r: r.source)
        for k in range(5):
            train = [r for i, r in enumerate(order) if i % 5 != k]
            out.append((f"fold{k}", train, order[k::5]))
    return out[:limit]


def baselines(train, spaces):
    return {
        "mean_pose": MeanPoseBaseline.fit(train),
        "time_mean": TimeMeanBaseline.fit(train),
        "linear": ModelPredictor(LinearBaseline(spaces, train)),
    }


class Pool:
    """Per-recording sums of one predictor over every fold."""

    def __init__(self):
        self.sums, self.counts, self.low, self.terms = [], [], [], []

    def add(self, predictor, recording, model):
        answer = predict_recording(predictor, recording)
        own = isinstance(predictor, ModelPredictor) and predictor.model is model
        guess = predicted_postures(model, recording) if own else unturned_postures(model, answer)
        low = lowdim_errors(guess, reactor_postures(model, recording.reactor))
        self.add_answer(answer, recording, float(low.sum()))

    def add_answer(self, answer, recording, low_sum=None):
        """One recording's answer (T, 15, 3) [m]; ``low_sum``: its summed low-dim error, or
        None where the answer has no posture space (the low-dim figures are then None)."""
        errors = per_frame_mpjpe_mm(answer, recording.reactor)
        self.sums.append(float(errors.sum()))
        self.counts.append(errors.size)
        self.low.append(low_sum)
        self.terms.append(
            recording_terms(answer, recording.reactor, recording.actor, recording.fps)
        )

    def report(self, draws):
        sums, counts = np.array(self.sums), np.array(self.counts, float)
        rng = np.random.default_rng(0)
        pick = rng.integers(0, sums.size, size=(draws, sums.size))
        mpjpe = sums[pick].sum(axis=1) / counts[pick].sum(axis=1)
        lowdim, lowdim_ci = None, None
        if None not in self.low:
            low = np.array(self.low, float)
            low_d = low[pick].sum(axis=1) / counts[pick].sum(axis=1)
            lowdim = float(low.sum() / counts.sum())
            lowdim_ci = [float(v) for v in np.percentile(low_d, [2.5, 97.5])]
        f, ci = figures(self.terms), bootstrap(self.terms, draws)
        return {
            "mpjpe_mm": float(sums.sum() / counts.sum()),
            "mpjpe_ci95_mm": [float(v) for v in np.percentile(mpjpe, [2.5, 97.5])],
            "lowdim_err": lowdim,
            "lowdim_ci95": lowdim_ci,
            "amplitude": f["amplitude"],
            "amplitude_ci95": ci["amplitude"],
            "speed_corr": f["speed_corr"],
            "speed_corr_ci95": ci["speed_corr"],
            "delay_s": f["delay_s"],
            "delay_ci95_s": ci["delay_s"],
            "recorded_delay_s": f["recorded_delay_s"],
            "recordings": len(self.terms),
        }


def run_case(data, case, configs, fold_limit, draws):
    dataset, interaction = case.split("/")
    recordings = load_dataset(data, interaction, [dataset])
    layered = [n for n, c in configs.items() if c.responds]
    names = list(configs) + [f"{n}_without_layer" for n in layered] + list(BASELINES)
    pools = {name: Pool() for name in names}
    seconds = {name: 0.0 for name in configs}
    choices = {name: [] for name in configs}
    for _, train, test in folds(recordings, fold_limit):
        models = {}
        for name, config in configs.items():
            start = time.perf_counter()
            models[name] = fit_interaction_model(train, config)
            seconds[name] += time.perf_counter() - start
            chosen = (models[name].metadata.get("response") or {}).get("chosen")
            choices[name].append(chosen)
        for name in layered:  # the same fit, its mapping's answer as it is (free)
            plain = models[name].mapping.without_response()
            models[f"{name}_without_layer"] = replace(models[name], mapping=plain)
        reference = next(iter(models.values()))
        spaces = fit_interaction_model(
            train,
            replace(
                ModelConfig(),
                mirror=False,
                epochs=0,
                shortcut="none",
                smoothing=0.0,
                min_amplitude=0.0,
            ),
        )
        fixed = baselines(train, spaces)
        for r in test:
            for name, model in models.items():
                pools[name].add(ModelPredictor(model), r, model)
            for name, predictor in fixed.items():
                pools[name].add(predictor, r, reference)
    out = {name: pool.report(draws) for name, pool in pools.items()}
    best = min(out[b]["mpjpe_mm"] for b in BASELINES)
    for name in [n for n in names if n not in BASELINES]:
        row = out[name]
        if name in configs:
            row["train_seconds"] = seconds[name]
            row["response_choices"] = choices[name]
        row["mpjpe_vs_best_baseline"] = row["mpjpe_mm"] / best
        row["targets"] = {
            "speed_corr>=0.3": row["speed_corr"] >= 0.3,
            "amplitude_0.7_to_1.3": 0.7 <= row["amplitude"] <= 1.3,
            "mpjpe<=1.03_best_baseline": row["mpjpe_mm"] <= 1.03 * best,
        }
    out["best_baseline_mm"] = best
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA)
    parser.add_argument("--cases", nargs="+", default=list(CASES))
    parser.add_argument("--candidates", nargs="+", default=["default", "default_rnn"])
    parser.add_argument("--time-limit", type=float, default=20.0, help="per fit, seconds")
    parser.add_argument("--draws", type=int, default=DRAWS, help="bootstrap draws")
    parser.add_argument("--quick", action="store_true", help="one case, 2 folds, few epochs")
    args = parser.parse_args(argv)
    if not (args.data / "MANIFEST.tsv").is_file():
        print(json.dumps({"error": f"no dataset folder with MANIFEST.tsv at {args.data}"}))
        return 2
    every = candidates(args.time_limit, 5 if args.quick else None)
    unknown = sorted(set(args.candidates) - set(every))
    if unknown:
        parser.error(f"unknown candidates {', '.join(unknown)}; known: {', '.join(every)}")
    configs = {name: every[name] for name in args.candidates}
    cases = args.cases[:1] if args.quick else args.cases
    report = {
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "time_limit_s": args.time_limit,
        "candidates": {name: config.to_json() for name, config in configs.items()},
        "cases": {},
    }
    for case in cases:
        report["cases"][case] = run_case(
            args.data, case, configs, 2 if args.quick else None, 200 if args.quick else args.draws
        )
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
