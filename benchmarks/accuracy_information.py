"""Accuracy of the planner's MI estimator against exact enumeration, on beliefs from real runs.

For each K and horizon T (no earlier plans), on the last agent's belief (200 planning
particles) after a few warm-up lengths and seeds of the paper scenario run at that K, prints
one JSON line: {"bench": "mi_accuracy", "bits": K, "T": T, "beliefs": ..., ...} with

* ``rule_err_max`` / ``rule_err_rms``: |I_bounded - I_all| per candidate, the same samples
  for both (common random numbers): the error of the bounded cell rule alone, nats;
* ``err_rms``: RMS over seeds and candidates of the default estimator (bounded rule, 16
  samples) minus exact enumeration; ``bias_max``: the largest |mean over seeds - exact|;
* ``spread``: mean over beliefs of max - min of the exact information over candidates;
* ``pick_exact_best``: fraction of decisions (belief x seed) choosing the exact best plan,
  ``pick_all``: the same for the every-cell rule, ``same_choice``: bounded and every-cell
  rules choosing the same plan from the same samples; ``regret``: mean exact loss, nats.

Exact enumeration is tractable for T = 1 at every K and T = 2 up to K = 4; where it is not
(T = 3, the planner's horizon), only the rule's error and ``same_choice`` are printed.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lmswarm.config import Scenario
from lmswarm.model.dynamics import all_sequences, rollout
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.information import exact_information, rb_information
from lmswarm.sim.simulator import simulate

NONE = np.empty((0, 3))


def run_beliefs(K: int, warms: list[int], seeds: list[int]) -> list[tuple]:
    """(X, W, s) of agent 3 after each warm-up length, plan particles subsampled to 200."""
    sc = Scenario().replace(quantizer={"bits": K})
    out = []
    for seed in seeds:
        for w in warms:
            r = simulate(sc.replace(scenario={"n_steps": w}), seed=seed)
            X, W = r.particles[3], r.weights[3]
            if len(X) > 200:
                idx = np.random.default_rng(seed).choice(len(X), 200, p=W)
                X, W = X[idx], np.full(200, 1 / 200)
            out.append((X, W, r.states[-1, 3]))
    return out


def accuracy(K: int, T: int, beliefs: list[tuple], reps: int, S: int) -> dict:
    sc = Scenario().replace(quantizer={"bits": K})
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    A = all_sequences(T)
    rule_err, err, bias, spread, pick, pick_all, same, regret = [], [], [], [], [], [], [], []
    for X, W, s in beliefs:
        poses = rollout(s, A, sc.dynamics)[:, :, :3]
        try:
            ex = exact_information(model, X, W, NONE, poses)
            spread.append(ex.max() - ex.min())
        except ValueError:
            ex = None
        est = []
        for q in range(reps):
            b = rb_information(model, X, W, NONE, A, poses, S, np.random.default_rng(q))
            a = rb_information(model, X, W, NONE, A, poses, S, np.random.default_rng(q), "all")
            est.append(b)
            rule_err.append(np.abs(b - a))
            cb, ca = int(np.argmax(b)), int(np.argmax(a))
            same.append(cb == ca)
            if ex is not None:
                err.append(b - ex)
                pick.append(cb == int(np.argmax(ex)))
                pick_all.append(ca == int(np.argmax(ex)))
                regret.append(ex.max() - ex[cb])
        if ex is not None:
            bias.append(np.abs(np.mean(est, axis=0) - ex).max())
    rule_err = np.concatenate(rule_err)
    head = {
        "bench": "mi_accuracy",
        "bits": K,
        "T": T,
        "beliefs": len(beliefs),
        "reps": reps,
        "mi_samples": S,
        "rule_err_max": float(f"{rule_err.max():.2e}"),
        "rule_err_rms": float(f"{np.sqrt(np.mean(rule_err**2)):.2e}"),
        "same_choice": round(float(np.mean(same)), 3),
    }
    if not err:
        return head
    err = np.concatenate(err)
    return head | {
        "err_rms": float(f"{np.sqrt(np.mean(err**2)):.2e}"),
        "bias_max": float(f"{np.max(bias):.2e}"),
        "spread": round(float(np.mean(spread)), 4),
        "pick_exact_best": round(float(np.mean(pick)), 3),
        "pick_all": round(float(np.mean(pick_all)), 3),
        "regret": round(float(np.mean(regret)), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bits", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6, 8])
    ap.add_argument("--T", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--warms", type=int, nargs="+", default=[4, 10, 25])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--samples", type=int, default=16)
    a = ap.parse_args()
    for K in a.bits:
        beliefs = run_beliefs(K, a.warms, a.seeds)
        for T in a.T:
            print(json.dumps(accuracy(K, T, beliefs, a.reps, a.samples)), flush=True)


if __name__ == "__main__":
    main()
