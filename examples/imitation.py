"""Imitation learning, closed loop: collect the planner's actions in the environment, fit a
softmax regression with numpy and scipy, fly it back as a planning method.

    pip install -e ".[envs]"
    python -m examples.imitation --episodes 20          # writes examples/imitation_weights.npz
    lmswarm table2 --runs 20 --seed 0 --methods proposed,random \\
        --method policy:examples.imitation:policy --out results/imitation

Run from the repository root (the method's module is found from the working directory). The
point is to show the loop closes, not to win: the policy sees one agent's observation
(``docs/envs.md``), a dozen hand-made features of it, and is linear in them.

Features (own frame: x ahead, y to the left): the belief mean's bearing (sin, cos) and distance
from the agent, the belief's entropy and effective sample size, whether this tick's measurement
is a detection, the tick, the nearest peer's bearing and distance (from its latest packet:
stale under loss), and the distances to the area's walls ahead and on either side. The
regression is multinomial over the 3 actions with the mask applied to the logits
(masked-out actions get probability 0), fitted by L-BFGS on the negative log-likelihood with a
small L2 penalty.
"""

from __future__ import annotations

import argparse
import functools
import os
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from lmswarm.config import Scenario

HERE = Path(__file__).resolve().parent
WEIGHTS = Path(os.environ.get("LMSWARM_IMITATION_WEIGHTS", HERE / "imitation_weights.npz"))
_SC = Scenario()
AREA, K, NO_DET = _SC.dynamics.area, _SC.scenario.n_steps, _SC.quantizer.levels**2


def features(obs: dict[str, np.ndarray]) -> np.ndarray:
    """``(F,)`` features of one observation (module docstring)."""
    x, y, phi = obs["pose"]
    c, s = np.cos(phi), np.sin(phi)

    def own_frame(dx, dy):
        return dx * c + dy * s, -dx * s + dy * c

    fx, fy = own_frame(obs["mean"][0] - x, obs["mean"][1] - y)
    r = np.hypot(fx, fy) + 1e-9
    peers = obs["peer_state"]
    if len(peers):
        d = np.hypot(peers[:, 0] - x, peers[:, 1] - y)
        j = int(np.argmin(d))
        px, py = own_frame(peers[j, 0] - x, peers[j, 1] - y)
        pr = np.hypot(px, py) + 1e-9
        peer = [px / pr, py / pr, min(pr / 1000.0, 2.0)]
    else:
        peer = [0.0, 0.0, 2.0]
    m = int(obs["measurement"][0])

    def wall(heading):  # distance to the area's edge along a heading, / area
        hx, hy = np.cos(heading), np.sin(heading)
        t = [((AREA if h > 0 else -AREA) - p) / h for p, h in ((x, hx), (y, hy)) if abs(h) > 1e-9]
        return min(t) / AREA

    return np.array(
        [
            1.0,
            fy / r,
            fx / r,
            min(r / 1000.0, 2.0),
            obs["entropy"][0] / 10.0,
            obs["ess"][0],
            float(0 <= m < NO_DET),
            obs["tick"][0] / K,
            *peer,
            wall(phi),
            wall(phi + np.pi / 2),
            wall(phi - np.pi / 2),
        ]
    )


def collect(episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features ``(M, F)``, masks ``(M, 3)`` and expert actions ``(M,)`` of every agent's
    decisions in ``episodes`` runs of the paper scenario flown by the expert."""
    from lmswarm.envs import parallel_env

    env = parallel_env(Scenario(), seed=seed)
    X, M, y = [], [], []
    for e in range(episodes):
        obs, infos = env.reset(seed=seed) if e == 0 else env.reset()
        while env.agents:
            for a in env.agents:
                X.append(features(obs[a]))
                M.append(infos[a]["action_mask"])
                y.append(infos[a]["expert_action"])
            obs, _, _, _, infos = env.step({a: infos[a]["expert_action"] for a in env.agents})
        print(f"episode {e + 1}/{episodes}: final RMSE {infos['agent_0']['rmse']:.1f}", flush=True)
    return np.array(X), np.array(M, dtype=bool), np.array(y)


def _log_softmax(Z: np.ndarray, mask: np.ndarray) -> np.ndarray:
    Z = np.where(mask, Z, -np.inf)
    zmax = Z.max(axis=1, keepdims=True)
    return Z - zmax - np.log(np.exp(Z - zmax).sum(axis=1, keepdims=True))


def fit(X: np.ndarray, mask: np.ndarray, y: np.ndarray, l2: float = 1e-3) -> np.ndarray:
    """Weights ``(3, F)`` of the masked softmax regression (L-BFGS on the mean NLL + L2)."""
    n, F = X.shape
    Y = np.eye(3)[y]

    def loss(w):
        W = w.reshape(3, F)
        logp = _log_softmax(X @ W.T, mask)
        P = np.exp(logp)
        nll = -np.sum(np.where(Y > 0, logp, 0.0)) / n
        grad = ((P - Y).T @ X) / n + 2 * l2 * W
        return nll + l2 * np.sum(W * W), grad.ravel()

    res = minimize(loss, np.zeros(3 * F), jac=True, method="L-BFGS-B")
    return res.x.reshape(3, F)


@functools.cache
def weights() -> np.ndarray:
    """The fitted weights ``(3, F)``, loaded once per process."""
    with np.load(WEIGHTS) as z:
        return z["W"]


def policy(observation: dict[str, np.ndarray], action_mask: np.ndarray) -> int:
    """The fitted policy: the most probable allowed action (the method ``policy:examples.
    imitation:policy``; weights from ``LMSWARM_IMITATION_WEIGHTS`` or next to this file)."""
    logits = weights() @ features(observation)
    return int(np.argmax(np.where(action_mask > 0, logits, -np.inf)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000, help="collection seed (not table2's)")
    ap.add_argument("--out", type=Path, default=WEIGHTS)
    a = ap.parse_args()
    X, M, y = collect(a.episodes, a.seed)
    W = fit(X, M, y)
    pred = np.argmax(np.where(M, X @ W.T, -np.inf), axis=1)
    counts = np.bincount(y, minlength=3)
    print(f"{len(y)} decisions; expert actions (straight, -w, +w): {counts.tolist()}")
    print(f"training accuracy {np.mean(pred == y):.3f} (majority {counts.max() / len(y):.3f})")
    np.savez(a.out, W=W)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
