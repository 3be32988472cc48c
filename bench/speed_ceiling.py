"""How much of the defender's movement can a causal answer time? Issue 19's speed target.

The speed correlation of any answer is the correlation of its joint speed, a causal
function of the attacker's past, with the recorded defender's. So a model fitted only to
predict the defender's speed from the attacker's past bounds what an answer can reach.
This bench measures such predictors on the folds of ``bench/responsive.py`` (SBU every
participant held out; K3HI 5 folds by source), pooled as ``evaluate`` pools the speed
correlation (within-recording deviations, summed over recordings):

* ``smooth_self_sigma_<k>``: the defender's own speed against its Gaussian smoothing
  (sigma k frames, not causal): how much of the curve is slow enough for a smooth answer;
* ``attacker_speed_lag_<k>``: the attacker's speed (smoothed, sigma 2 frames) k frames
  earlier;
* ``progress_template``: the training defenders' normalised speed by attack progress (the
  response layer's progress, 24 bins to twice the median attack);
* ``ridge_<target>_lambda_<l>``: ridge on progress and time bins, the attacker's speed at
  7 lags, its hands', feet's and head's speeds at 3 lags, the attacker's torso distance to the
  defender's starting torso (live, the robot's place is known; the defender's own later steps
  would leak its movement);
  target the defender's speed, each recording normalised (``norm``) or only centred
  (``raw``);
* ``ridge_approach_lambda_<l>``: the same (``norm``) plus how the attacker's hands and feet
  come at the defender: their least distance to the defender's starting torso and head
  (8 bins), its rate of approach, both at 5 lags (0-12 frames), and the attacker's torso
  approach (features standardised);
* ``ridge_other_dataset_lambda_<l>``: the ``norm`` ridge with the other dataset's
  recordings of the same interaction added to every training fold (SBU's to K3HI's and
  back; both are 15-joint Kinect skeletons);
* ``kernel_ridge_gamma_<g>``: kernel ridge with a Gaussian kernel ``exp(-g |x - x'|^2)`` on
  the ``norm`` ridge's inputs, standardised (penalty 10): a nonlinear map of the same
  inputs.

The best of these (``best_causal_predictor``, with its name and a 95 % bootstrap interval
over recordings) is chosen on the test folds themselves, so it is an optimistic figure.

And what untimed movement costs in MPJPE (``untimed_motion``): the training mean pose plus
``gain`` times another training defender's own deviation from its mean, aligned by time
since the start: MPJPE over the mean pose's, amplitude, speed correlation.

Prints one JSON document (about a minute for the four cases).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nao_duet.interaction.bodyframe import to_body_frame  # noqa: E402
from nao_duet.interaction.datasets import load_dataset  # noqa: E402
from nao_duet.interaction.evaluate import per_frame_mpjpe_mm  # noqa: E402
from nao_duet.interaction.layouts import HUMAN_INDEX  # noqa: E402
from nao_duet.interaction.place import ReactorPlace  # noqa: E402
from nao_duet.interaction.responsiveness import (  # noqa: E402
    figures,
    joint_speed,
    recording_terms,
)
from responsive import folds as responsive_folds  # noqa: E402  (bench/, beside this)
from scipy.ndimage import gaussian_filter1d  # noqa: E402

DEFAULT_DATA = REPO / ".." / "shared" / "data"
CASES = ("sbu/punching", "sbu/kicking", "k3hi/punching", "k3hi/kicking")
TORSO = HUMAN_INDEX["torso"]
GROUPS = [
    [i for name, i in HUMAN_INDEX.items() if part in name] for part in ("hand", "foot", "head")
]
HEAD = HUMAN_INDEX["head"]
APPROACH_LAGS = (0, 3, 6, 9, 12)
KERNEL_GAMMAS = (0.002, 0.01)
KERNEL_PENALTY = 10.0


def folds(recordings):
    """(train indices, test indices) of ``bench/responsive.py``'s folds."""
    index = {id(r): i for i, r in enumerate(recordings)}
    for _, train, test in responsive_folds(recordings):
        yield [index[id(r)] for r in train], [index[id(r)] for r in test]


def _sums(pairs) -> np.ndarray:
    """Per recording, the centred sums (sxy, sxx, syy) of an (answer, recorded) pair."""
    out = []
    for x, y in pairs:
        x, y = x - x.mean(), y - y.mean()
        out.append((x @ y, x @ x, y @ y))
    return np.array(out)


def pooled(pairs) -> float:
    """Within-recording correlation of every (answer, recorded) speed pair, pooled."""
    sxy, sxx, syy = _sums(pairs).sum(axis=0)
    return float(sxy / np.sqrt(sxx * syy))


def interval(pairs, draws: int = 2000) -> list[float]:
    """95 % bootstrap interval of :func:`pooled`, recordings resampled (as evaluate's)."""
    sums = _sums(pairs)
    pick = np.random.default_rng(0).integers(0, len(sums), size=(draws, len(sums)))
    drawn = sums[pick].sum(axis=1)
    values = drawn[:, 0] / np.sqrt(drawn[:, 1] * drawn[:, 2])
    return [float(v) for v in np.percentile(values, [2.5, 97.5])]


def ema(x: np.ndarray, alpha: float) -> np.ndarray:
    out, acc = np.empty_like(x), x[0]
    for t, v in enumerate(x):
        acc = alpha * v + (1 - alpha) * acc
        out[t] = acc
    return out


def lagged(x: np.ndarray, lag: int) -> np.ndarray:
    return np.concatenate([np.full(lag, x[0]), x[: x.size - lag]]) if lag else x


def bins(progress: np.ndarray, median: float, count: int = 24) -> np.ndarray:
    return np.clip((progress / median * count / 2).astype(int), 0, count - 1)


def features(speed, median, groups, distance):
    """Causal features of one recording, (T - 1, F)."""
    n = speed.size
    progress = np.concatenate([[0.0], np.cumsum(speed)])[:-1]
    columns = [np.eye(36)[np.clip((progress / median * 12).astype(int), 0, 35)]]
    columns.append(np.eye(25)[np.clip(np.arange(n) // 3, 0, 24)])
    smooth = ema(speed, 0.4)
    columns += [lagged(smooth, lag)[:, None] for lag in range(0, 19, 3)]
    for g in groups:
        columns += [lagged(ema(g, 0.4), lag)[:, None] for lag in (0, 6, 12)]
    columns += [distance[:n, None], np.ones((n, 1))]
    return np.concatenate(columns, axis=1)


def approach(recording) -> np.ndarray:
    """How the attacker's hands and feet come at the defender's starting place, (T - 1, F)."""
    fps = recording.fps
    place = ReactorPlace.from_frame(recording.reactor[0])
    turn, origin = place.rotation_t(), np.array(place.torso)
    actor = (recording.actor - origin) @ turn
    head = (recording.reactor[0, HEAD] - origin) @ turn
    columns = []
    for group in GROUPS[:2]:
        for target in (np.zeros(3), head):
            d = ema(np.linalg.norm(actor[:, group] - target, axis=-1).min(axis=1), 0.5)
            v = ema(np.concatenate([[0.0], -np.diff(d)]) * fps, 0.5)
            for lag in APPROACH_LAGS:
                dl, vl = lagged(d, lag), lagged(v, lag)
                columns.append(np.eye(9)[np.digitize(dl, np.linspace(0.2, 1.6, 8))])
                columns += [vl[:, None], (vl * (dl < 0.8))[:, None]]
                columns.append(np.maximum(vl, 0)[:, None] / (dl[:, None] + 0.2))
    torso = ema(np.linalg.norm(actor[:, TORSO, [0, 2]], axis=-1), 0.5)
    columns.append(np.eye(9)[np.digitize(torso, np.linspace(0.4, 2.0, 8))])
    closing = ema(np.concatenate([[0.0], -np.diff(torso)]) * fps, 0.5)
    columns += [lagged(closing, lag)[:, None] for lag in (0, 6, 12)]
    return np.concatenate(columns, axis=1)[1:]


def prepared(data: pathlib.Path, dataset: str, interaction: str) -> dict:
    """Per recording of one dataset and interaction: what the predictors read."""
    recs = load_dataset(data, interaction, [dataset])
    fps = recs[0].fps
    reactor = [to_body_frame(r.reactor) for r in recs]
    reactor = [p - p[:, TORSO : TORSO + 1] for p in reactor]
    actor = [to_body_frame(r.actor) for r in recs]
    s = [joint_speed(p, fps) for p in reactor]
    a = [joint_speed(p, fps) for p in actor]
    g = [
        [np.linalg.norm(np.diff(p[:, grp], axis=0), axis=-1).mean(axis=1) * fps for grp in GROUPS]
        for p in actor
    ]
    d = [np.linalg.norm(r.actor[1:, TORSO] - r.reactor[:1, TORSO], axis=-1) for r in recs]
    progress = [np.concatenate([[0.0], np.cumsum(x)])[:-1] for x in a]
    return {"recs": recs, "reactor": reactor, "s": s, "a": a, "g": g, "d": d, "progress": progress}


def normalised(s: np.ndarray) -> np.ndarray:
    return (s - s.mean()) / (s.std() + 1e-9)


def ridge_pairs(x_of, train, test, y_of, lam, extra=(), standardise=False):
    """Fit ridge on ``train`` (+ ``extra`` rows) and pair its prediction with each test speed."""
    x = np.concatenate([x_of(i) for i in train] + [e[0] for e in extra])
    y = np.concatenate([y_of(i) for i in train] + [e[1] for e in extra])
    mean, sd = np.zeros(x.shape[1]), np.ones(x.shape[1])
    if standardise:  # the last column is the constant
        mean[:-1], sd[:-1] = x[:, :-1].mean(axis=0), x[:, :-1].std(axis=0)
        sd[sd < 1e-6] = 1.0
    x = (x - mean) / sd
    w = np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T @ y)
    return [(((x_of(i) - mean) / sd) @ w, i) for i in test]


def _gaussian(a: np.ndarray, b: np.ndarray, gamma: float) -> np.ndarray:
    squared = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None] - 2.0 * a @ b.T
    return np.exp(-gamma * np.maximum(squared, 0.0))


def kernel_ridge(train_x, train_y, test_x, gamma, penalty=KERNEL_PENALTY):
    """Kernel ridge (Gaussian kernel) on standardised inputs; one prediction per test set."""
    x = np.concatenate(train_x)
    mean, sd = x.mean(axis=0), x.std(axis=0) + 1e-9
    x = (x - mean) / sd
    weights = np.linalg.solve(
        _gaussian(x, x, gamma) + penalty * np.eye(len(x)), train_y - train_y.mean()
    )
    return [_gaussian((t - mean) / sd, x, gamma) @ weights for t in test_x]


def run_case(data: pathlib.Path, case: str) -> dict:
    dataset, interaction = case.split("/")
    own = prepared(data, dataset, interaction)
    recs, reactor, s, a, g, d, progress = (
        own[k] for k in ("recs", "reactor", "s", "a", "g", "d", "progress")
    )
    fps = recs[0].fps
    out: dict = {"recordings": len(recs), "frames_median": int(np.median([x.size for x in s]))}
    for sigma in (1, 2, 3, 5):
        out[f"smooth_self_sigma_{sigma}"] = pooled([(gaussian_filter1d(y, sigma), y) for y in s])
    for lag in (0, 3, 6, 9, 12):
        out[f"attacker_speed_lag_{lag}"] = pooled(
            [(lagged(gaussian_filter1d(x, 2), lag), y) for x, y in zip(a, s, strict=True)]
        )
    pairs = []
    for train, test in folds(recs):
        median = float(np.median([progress[i][-1] for i in train]))
        total, count = np.zeros(24), np.zeros(24)
        for i in train:
            b = bins(progress[i], median)
            np.add.at(total, b, (s[i] - s[i].mean()) / (s[i].std() + 1e-9))
            np.add.at(count, b, 1)
        template = total / np.maximum(count, 1)
        pairs += [(template[bins(progress[i], median)], s[i]) for i in test]
    out["progress_template"] = pooled(pairs)
    kept = {"progress_template": interval(pairs)}
    for target in ("norm", "raw"):
        for lam in (1.0, 10.0, 100.0, 1000.0):
            pairs = []
            for train, test in folds(recs):
                median = float(np.median([progress[i][-1] for i in train]))

                def inputs(i, median=median):
                    return features(a[i], median, g[i], d[i])

                def target_of(i, target=target):
                    return normalised(s[i]) if target == "norm" else s[i] - s[i].mean()

                found = ridge_pairs(inputs, train, test, target_of, lam)
                pairs += [(p, s[i]) for p, i in found]
            out[f"ridge_{target}_lambda_{lam:g}"] = pooled(pairs)
            kept[f"ridge_{target}_lambda_{lam:g}"] = interval(pairs)
    near = [approach(r) for r in recs]
    other = prepared(data, "k3hi" if dataset == "sbu" else "sbu", interaction)
    for lam in (100.0, 1000.0, 3000.0):
        pairs, crossed = [], []
        for train, test in folds(recs):
            median = float(np.median([progress[i][-1] for i in train]))

            def base(i, median=median):
                return features(a[i], median, g[i], d[i])

            def both(i, base=base):
                return np.concatenate([near[i], base(i)], axis=1)

            def target(i):
                return normalised(s[i])

            found = ridge_pairs(both, train, test, target, lam, standardise=True)
            pairs += [(p, s[i]) for p, i in found]
            o_median = float(np.median([p[-1] for p in other["progress"]]))
            extra = [
                (
                    features(other["a"][j], o_median, other["g"][j], other["d"][j]),
                    normalised(other["s"][j]),
                )
                for j in range(len(other["recs"]))
            ]
            found = ridge_pairs(base, train, test, target, lam, extra=extra)
            crossed += [(p, s[i]) for p, i in found]
        for name, got in (("approach", pairs), ("other_dataset", crossed)):
            out[f"ridge_{name}_lambda_{lam:g}"] = pooled(got)
            kept[f"ridge_{name}_lambda_{lam:g}"] = interval(got)
    for gamma in KERNEL_GAMMAS:
        pairs = []
        for train, test in folds(recs):
            median = float(np.median([progress[i][-1] for i in train]))
            x = [features(a[i], median, g[i], d[i])[:, :-1] for i in train]
            y = np.concatenate([normalised(s[i]) for i in train])
            found = kernel_ridge(
                x, y, [features(a[i], median, g[i], d[i])[:, :-1] for i in test], gamma
            )
            pairs += [(p, s[i]) for p, i in zip(found, test, strict=True)]
        out[f"kernel_ridge_gamma_{gamma:g}"] = pooled(pairs)
        kept[f"kernel_ridge_gamma_{gamma:g}"] = interval(pairs)
    best = max(kept, key=out.get)
    out["best_causal_predictor"] = out[best]
    out["best_causal_predictor_name"] = best
    out["best_causal_predictor_ci95"] = kept[best]
    rng = np.random.default_rng(0)
    untimed = []
    base = None
    for gain in (0.0, 0.5, 0.7, 1.0):
        err_sum = err_count = 0.0
        terms = []
        for train, test in folds(recs):
            mean = np.concatenate([reactor[i] for i in train]).mean(axis=0)
            for i in test:
                other = reactor[train[rng.integers(len(train))]]
                index = np.minimum(np.arange(reactor[i].shape[0]), other.shape[0] - 1)
                answer = mean + gain * (other - other.mean(axis=0))[index]
                e = per_frame_mpjpe_mm(answer, recs[i].reactor)
                err_sum, err_count = err_sum + e.sum(), err_count + e.size
                terms.append(recording_terms(answer, recs[i].reactor, recs[i].actor, fps))
        mpjpe = err_sum / err_count
        base = mpjpe if base is None else base
        f = figures(terms)
        untimed.append(
            {
                "gain": gain,
                "mpjpe_mm": mpjpe,
                "mpjpe_vs_mean_pose": mpjpe / base,
                "amplitude": f["amplitude"],
                "speed_corr": f["speed_corr"],
            }
        )
    out["untimed_motion"] = untimed
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    args = parser.parse_args(argv)
    if not (args.data / "MANIFEST.tsv").is_file():
        print(json.dumps({"error": f"no dataset folder with MANIFEST.tsv at {args.data}"}))
        return 2
    report = {case: run_case(args.data, case) for case in args.cases}
    print(json.dumps(report, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
