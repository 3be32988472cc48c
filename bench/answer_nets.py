"""Issue 19's last named candidates: a net whose loss weighs the defender's speed, and a
mixture density output that keeps several answers instead of averaging them.

Same folds as ``bench/responsive.py`` (SBU every participant held out; K3HI 5 folds by
source), the answers pooled and scored as ``evaluate`` scores them: MPJPE [mm] (reactor
root-relative in its body frame), amplitude, speed correlation, delay [s], with 95 %
bootstrap intervals over the held-out recordings, against the mean pose and the time mean
fitted on the same training folds. Every net reads, per frame, causally: the attacker's
body-frame, torso-relative posture in its PCA space (90 % of the variance, training
folds) at lags 0, 3, 6, 9, 12 frames and its 3-frame velocity, the attack's progress (12
bins, as the response layer's) and the attacker's place in the defender's starting frame
(``nao_duet.interaction.place``). 10 tanh hidden units (the paper's size), Adam, early
stopping on a fifth of the training recordings, the output in the defender's PCA space
(95 %), each answer then smoothed by a 0.1 s moving average (the default model's):

* ``net_mse``: plain squared error (with a linear skip: the net's share of the answer is
  learned);
* ``net_speed_loss_<b>``: plus ``b`` times the squared error of the answer's mean joint
  speed against the defender's, frame by frame (normalised by its variance);
* ``mdn_mode``: 4 Gaussian components (diagonal), the answer the mean of the most probable
  one, so that several answers are kept instead of their average.

Prints one JSON document (about 40 s per seed for the four cases on this 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

import numpy as np
import torch

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nao_duet.interaction.bodyframe import to_body_frame  # noqa: E402
from nao_duet.interaction.datasets import load_dataset  # noqa: E402
from nao_duet.interaction.layouts import HUMAN_INDEX  # noqa: E402
from nao_duet.interaction.place import ReactorPlace  # noqa: E402
from nao_duet.interaction.response import alpha_for, smooth  # noqa: E402
from responsive import Pool, folds  # noqa: E402  (bench/, beside this)

DEFAULT_DATA = REPO / ".." / "shared" / "data"
CASES = ("sbu/punching", "sbu/kicking", "k3hi/punching", "k3hi/kicking")
TORSO = HUMAN_INDEX["torso"]
LAGS = (0, 3, 6, 9, 12)
PROGRESS_BINS = 13
HIDDEN = 10
COMPONENTS = 4
SMOOTHING_S = 0.1
CANDIDATES = {"net_mse": 0.0, "net_speed_loss_1": 1.0, "net_speed_loss_5": 5.0, "mdn_mode": None}


def pca(rows: np.ndarray, keep: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the leading axes (k, D) that keep ``keep`` of the variance."""
    mean = rows.mean(axis=0)
    _, s, vt = np.linalg.svd(rows - mean, full_matrices=False)
    share = np.cumsum(s**2) / (s**2).sum()
    return mean, vt[: int(np.searchsorted(share, keep)) + 1]


def lagged(x: np.ndarray, lag: int) -> np.ndarray:
    return np.concatenate([np.repeat(x[:1], lag, 0), x[: len(x) - lag]]) if lag else x


def flat(p: np.ndarray) -> np.ndarray:
    return p.reshape(len(p), -1)


class Prepared:
    """One recording's body-frame skeletons and the attacker's place."""

    def __init__(self, recording):
        self.recording = recording
        reactor = to_body_frame(recording.reactor)
        actor = to_body_frame(recording.actor)
        self.reactor = reactor - reactor[:, TORSO : TORSO + 1]
        self.actor = actor - actor[:, TORSO : TORSO + 1]
        self.place = ReactorPlace.from_frame(recording.reactor[0]).of_actor(recording.actor)
        step = np.linalg.norm(np.diff(self.actor, axis=0), axis=-1).mean(axis=1)
        self.path = np.concatenate([[0.0], np.cumsum(step)])

    def features(self, actor_mean, actor_axes, median_path) -> np.ndarray:
        a = (flat(self.actor) - actor_mean) @ actor_axes.T
        columns = [lagged(a, k) for k in LAGS] + [a - lagged(a, 3)]
        progress = np.clip((self.path / median_path * 6).astype(int), 0, PROGRESS_BINS - 1)
        columns += [np.eye(PROGRESS_BINS)[progress], self.place]
        return np.concatenate(columns, axis=1)


class Net(torch.nn.Module):
    """10 tanh units; a linear skip (``components`` 0) or a mixture density head."""

    def __init__(self, inputs: int, outputs: int, components: int):
        super().__init__()
        self.components, self.outputs = components, outputs
        self.hidden = torch.nn.Sequential(torch.nn.Linear(inputs, HIDDEN), torch.nn.Tanh())
        if components:
            self.means = torch.nn.Linear(HIDDEN, components * outputs)
            self.log_sd = torch.nn.Linear(HIDDEN, components * outputs)
            self.logits = torch.nn.Linear(HIDDEN, components)
        else:
            self.out = torch.nn.Linear(HIDDEN, outputs)
            self.skip = torch.nn.Linear(inputs, outputs)

    def forward(self, x):
        h = self.hidden(x)
        if not self.components:
            return self.out(h) + self.skip(x)
        shape = (x.shape[0], self.components, self.outputs)
        return self.logits(h), self.means(h).view(shape), self.log_sd(h).view(shape).clamp(-5, 3)

    def nll(self, x, y):
        logits, means, log_sd = self(x)
        z = (y[:, None] - means) / log_sd.exp()
        lp = torch.log_softmax(logits, -1) + (-0.5 * z**2 - log_sd).sum(-1)
        return -torch.logsumexp(lp, -1).mean()

    def answer(self, x):
        if not self.components:
            return self(x)
        logits, means, _ = self(x)
        return means[torch.arange(len(x)), logits.argmax(-1)]


def fit_net(fit, val, speed_weight, components, back, seed, steps=800):
    """Train on ``fit`` = (x, y, continues) with early stopping on ``val`` = (x, y)."""
    torch.manual_seed(seed)
    x, y, continues = (torch.tensor(v) for v in fit)
    xv, yv = (torch.tensor(v) for v in val)
    net = Net(x.shape[1], y.shape[1], components)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-3)
    back = torch.tensor(back)

    def speed(z):  # mean joint speed [m/frame] of the positions the posture rows give
        return ((z[1:] - z[:-1]) @ back).view(len(z) - 1, -1, 3).norm(dim=-1).mean(dim=-1)

    recorded = speed(y)
    best, kept = np.inf, None
    for step in range(steps):
        if step % 10 == 0:
            with torch.no_grad():
                v = float(net.nll(xv, yv) if components else ((net(xv) - yv) ** 2).mean())
            if v < best:
                best, kept = v, {k: t.clone() for k, t in net.state_dict().items()}
            elif step > 50 and v > 1.05 * best:
                break
        optimiser.zero_grad()
        if components:
            loss = net.nll(x, y)
        else:
            z = net(x)
            loss = ((z - y) ** 2).mean()
            if speed_weight:
                miss = (speed(z) - recorded)[continues[1:]]
                loss = loss + speed_weight * (miss**2).mean() / recorded.var()
        loss.backward()
        optimiser.step()
    net.load_state_dict(kept)
    return net


class Spaces:
    """One training fold's posture spaces and scalings."""

    def __init__(self, train: list[Prepared], held: set[int]):
        self.actor_mean, self.actor_axes = pca(np.concatenate([flat(p.actor) for p in train]), 0.9)
        self.mean, self.axes = pca(np.concatenate([flat(p.reactor) for p in train]), 0.95)
        self.median_path = float(np.median([p.path[-1] for p in train]))
        fit_x, fit_y, continues = self.rows([p for i, p in enumerate(train) if i not in held])
        val_x, val_y, _ = self.rows([p for i, p in enumerate(train) if i in held])
        self.x_mean, self.x_sd = fit_x.mean(axis=0), fit_x.std(axis=0)
        self.x_sd[self.x_sd < 1e-3] = 1.0  # a progress bin no fit recording reaches
        self.y_mean, self.y_sd = fit_y.mean(axis=0), fit_y.std(axis=0) + 1e-9
        self.fit = (self.x(fit_x), self.y(fit_y), continues)
        self.val = (self.x(val_x), self.y(val_y))
        self.back = (self.y_sd[:, None] * self.axes).astype(np.float32)

    def rows(self, group):
        x = np.concatenate([self.features(p) for p in group])
        y = np.concatenate([(flat(p.reactor) - self.mean) @ self.axes.T for p in group])
        starts = [np.r_[False, np.ones(len(p.reactor) - 1, bool)] for p in group]
        return x, y, np.concatenate(starts)

    def features(self, p: Prepared) -> np.ndarray:
        return p.features(self.actor_mean, self.actor_axes, self.median_path)

    def x(self, x):
        return ((x - self.x_mean) / self.x_sd).astype(np.float32)

    def y(self, y):
        return ((y - self.y_mean) / self.y_sd).astype(np.float32)

    def answer(self, net, p: Prepared, alpha: float) -> np.ndarray:
        """The net's answer to one recording: skeletons (T, 15, 3) [m], smoothed."""
        with torch.no_grad():
            z = net.answer(torch.tensor(self.x(self.features(p)))).numpy()
        postures = (z * self.y_sd + self.y_mean) @ self.axes + self.mean
        return smooth(postures, alpha).reshape(-1, 15, 3)


def baselines(train: list[Prepared], test: list[Prepared], pools: dict) -> None:
    """The training mean pose and mean by time since the start, answered to ``test``."""
    mean_pose = np.concatenate([p.reactor for p in train]).mean(axis=0)
    longest = max(len(p.reactor) for p in train)
    total, count = np.zeros((longest, 15, 3)), np.zeros(longest)
    for p in train:
        total[: len(p.reactor)] += p.reactor
        count[: len(p.reactor)] += 1
    by_time = total / np.maximum(count, 1)[:, None, None]
    for p in test:
        frames = len(p.reactor)
        pools["mean_pose"].add_answer(np.repeat(mean_pose[None], frames, 0), p.recording)
        by_frame = by_time[np.minimum(np.arange(frames), longest - 1)]
        pools["time_mean"].add_answer(by_frame, p.recording)


def run_case(data, case, seed, draws, fold_limit=None):
    dataset, interaction = case.split("/")
    recordings = load_dataset(data, interaction, [dataset])
    pools = {name: Pool() for name in ("mean_pose", "time_mean", *CANDIDATES)}
    alpha = alpha_for(SMOOTHING_S, recordings[0].fps)
    for _, train, test in folds(recordings, fold_limit):
        train, test = [Prepared(r) for r in train], [Prepared(r) for r in test]
        baselines(train, test, pools)
        rng = np.random.default_rng(seed)
        held = set(rng.choice(len(train), max(1, len(train) // 5), replace=False).tolist())
        spaces = Spaces(train, held)
        for name, weight in CANDIDATES.items():
            components = COMPONENTS if weight is None else 0
            net = fit_net(spaces.fit, spaces.val, weight or 0.0, components, spaces.back, seed)
            for p in test:
                pools[name].add_answer(spaces.answer(net, p, alpha), p.recording)
    out = {name: pool.report(draws) for name, pool in pools.items()}
    best = min(out["mean_pose"]["mpjpe_mm"], out["time_mean"]["mpjpe_mm"])
    for name in CANDIDATES:
        row = out[name]
        row["mpjpe_vs_best_baseline"] = row["mpjpe_mm"] / best
        row["targets"] = {
            "speed_corr>=0.3": row["speed_corr"] >= 0.3,
            "amplitude_0.7_to_1.3": 0.7 <= row["amplitude"] <= 1.3,
            "mpjpe<=1.03_best_baseline": row["mpjpe_vs_best_baseline"] <= 1.03,
        }
    out["best_baseline_mm"] = best
    out["recordings"] = len(pools["mean_pose"].terms)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--draws", type=int, default=2000, help="bootstrap draws")
    parser.add_argument("--quick", action="store_true", help="one case, 2 folds (smoke runs)")
    args = parser.parse_args(argv)
    if not (args.data / "MANIFEST.tsv").is_file():
        print(json.dumps({"error": f"no dataset folder with MANIFEST.tsv at {args.data}"}))
        return 2
    torch.set_num_threads(1)  # deterministic, and the machine's other core stays free
    cases = args.cases[:1] if args.quick else args.cases
    report = {"cpus": os.cpu_count(), "load_average": list(os.getloadavg()), "cases": {}}
    for case in cases:
        report["cases"][case] = {
            f"seed_{seed}": run_case(
                args.data, case, seed, 200 if args.quick else args.draws, 2 if args.quick else None
            )
            for seed in args.seeds
        }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
