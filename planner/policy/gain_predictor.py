"""The gain predictor: what each candidate would truly cover, read off what the flight's model knows.

The model-based rule scores a candidate by the *known* surface it would cover; surface no frame has seen yet
counts only through the box prior. In the set-cover env the true gain of every grid cell is known (the
asymmetric critic's ``truth`` channels). This network is fitted there, on training worlds, from the actor's
own inputs (the gain and prior maps, the visits, the state) onto those true-gain maps; the actor then reads
its prediction beside the maps (``setcover_sb3.GainMapFeatures``), frozen, inside the shipped policy.pt. The
flight needs nothing else: the prediction is computed from the same observation the actor already gets.

Fully connected, as the actor's trunk is: the 6 × 36 maps are small enough to see at once, and one torch
thread runs the three layers over a 256-state batch in ~2 ms (three 3×3 convs cost ~10× that here).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from planner import setcover_env as sc

ROLLOUT_EPS = (0.0, 0.2, 0.5)
MIX = 0.5  # the demonstrations' score: this share of the predicted true gain, the rest the rule's gain + prior  # greedy rollouts with this share of random cells: states off the rule's own path


class GainPredictor(nn.Module):
    """maps (N_MAP_CHANNELS × E × A) and state (STATE_DIM) → predicted truth maps (N_TRUTH_CHANNELS × E × A),
    in the truth channels' units (10 × true new coverage share, clipped to 1)."""

    def __init__(self, hidden: int = 512) -> None:
        super().__init__()
        n_in = sc.N_MAP_CHANNELS * sc.GRID_E * sc.GRID_A + sc.STATE_DIM
        self.net = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, sc.N_TRUTH_CHANNELS * sc.GRID_E * sc.GRID_A))

    def forward(self, maps: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        z = torch.cat([maps.float().flatten(1), state.float()], dim=1)
        # a linear head, clipped only when read: a sigmoid's flat tails starved the fit (most cells gain nothing)
        return self.net(z).reshape(-1, sc.N_TRUTH_CHANNELS, sc.GRID_E, sc.GRID_A)

    def predict(self, maps: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The prediction in the truth channels' range [0, 1]."""
        return self.forward(maps, state).clamp(0.0, 1.0)


def rollout_samples(worlds: Sequence[sc.World], seed: int = 0, aim: bool = False, nudge: bool = False,
                    start: str = "far", noise: sc.GainNoise | None = None,
                    eps: Sequence[float] = ROLLOUT_EPS) -> dict[str, np.ndarray]:
    """The actor's observation and the true-gain maps at every decision of greedy (``greedy_actions``' rule)
    and ε-greedy missions, one per world and initial azimuth column (``setcover_env.EVAL_START_COLUMNS``) for each ε."""
    keep: dict[str, list[np.ndarray]] = {"maps": [], "state": [], "truth": []}
    starts = sc.EVAL_START_COLUMNS
    for k, e in enumerate(eps):
        b = sc.SetCoverBatch(worlds, len(worlds) * len(starts), seed + k, 0.02, None, aim, nudge, 0, noise, start)
        for i in range(b.n):
            b.reset(i, world=i // len(starts), init_az=starts[i % len(starts)])
        rng = np.random.default_rng(seed + 1000 + k)
        while not b.done().all():
            o = b.observe()
            for key in keep:
                keep[key].append(o[key].astype(np.float16 if key != "state" else np.float32))
            cells = sc.greedy_cells(b)
            rand = rng.integers(sc.GRID, size=b.n)
            take = (rng.random(b.n) < e) & ~b.flown_mask[np.arange(b.n), rand]
            b.step(sc.cell_actions(b, np.where(take, rand, cells)))
    return {k: np.concatenate(v) for k, v in keep.items()}


def fit_predictor(samples: dict[str, np.ndarray], epochs: int = 12, seed: int = 0, hidden: int = 512,
                  say: Callable[[str], Any] = print) -> tuple[GainPredictor, dict]:
    """Least squares on a seeded 90 / 10 split; ``info`` has the held-out MSE and R² (against predicting each
    cell's mean), per epoch and final."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    maps = torch.as_tensor(samples["maps"].astype(np.float32))
    state = torch.as_tensor(samples["state"].astype(np.float32))
    truth = torch.as_tensor(samples["truth"].astype(np.float32))
    n = len(maps)
    if n < 20:
        raise ValueError(f"{n} samples are too few to fit the gain predictor")
    perm = torch.randperm(n, generator=gen)
    val, train = perm[: max(1, n // 10)], perm[max(1, n // 10):]
    net = GainPredictor(hidden)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    base = float(((truth[val] - truth[train].mean(0)) ** 2).mean())
    history = []
    for ep in range(int(epochs)):
        order = train[torch.randperm(len(train), generator=gen)]
        for i in range(0, len(order), 256):
            j = order[i:i + 256]
            loss = ((net(maps[j], state[j]) - truth[j]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            mse = float(((net.predict(maps[val], state[val]) - truth[val]) ** 2).mean())
        history.append({"epoch": ep + 1, "val_mse": round(mse, 6), "val_r2": round(1.0 - mse / max(base, 1e-12), 4)})
        say(f"gain predictor epoch {ep + 1}/{epochs}: held-out MSE {mse:.5f}, R² {history[-1]['val_r2']:.3f}")
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    info = {"samples": int(n), "epochs": int(epochs), "hidden": int(hidden), "seed": int(seed),
            "val_mse": history[-1]["val_mse"] if history else None,
            "val_r2": history[-1]["val_r2"] if history else None, "history": history}
    return net, info


def predicted_cells(net: Any, maps: np.ndarray, state: np.ndarray, cur_az_col: np.ndarray) -> np.ndarray:
    """(B, GRID) the predicted true gain of every grid cell as a share of the surface, from the actor's
    ``maps`` (B, C, E, A) and ``state`` (B, STATE_DIM) and the current view's azimuth column (B,)."""
    with torch.no_grad():
        pred = net.predict(torch.as_tensor(np.asarray(maps, np.float32)),
                           torch.as_tensor(np.asarray(state, np.float32))).numpy()
    # the maps are rolled so the current view is column 0: back to the grid's own columns
    cells = sc.roll_cells(pred.transpose(0, 2, 3, 1), (-np.asarray(cur_az_col)) % sc.GRID_A)
    return cells.reshape(len(pred), -1) / 10.0  # the truth channels are 10 × the share


def predicted_gain(net: Any, batch: sc.SetCoverBatch) -> np.ndarray:
    """(B, GRID) the predicted true gain of every grid cell, in the world's reference samples (the rule's units)."""
    o = batch.observe()
    _, caz = sc.direction_cell(batch.cur[:, 1], batch.cur[:, 2])
    return predicted_cells(net, o["maps"], o["state"], caz) * batch.pool_nref[batch.wid][:, None]


def flight_snap_score(net: Any, obs: dict[str, np.ndarray], scores: sc.GridScores, cur_az_col: int,
                      mix: float) -> np.ndarray:
    """(GRID,) the flown snap's score with a predictor: ``mix`` × the predicted true gain + (1 − ``mix``) × the
    rule's gain + prior, both in the surface one prior share stands for (the env's reference samples)."""
    pred = predicted_cells(net, obs["maps"][None], obs["state"][None], np.array([cur_az_col]))[0]
    return mix * pred * scores.prior_scale + (1.0 - mix) * scores.snap_score()


def mixed_score(batch: sc.SetCoverBatch, net: Any, mix: float = MIX) -> np.ndarray:
    """(B, GRID) ``mix`` × the predicted true gain + (1 − ``mix``) × the rule's own gain + prior."""
    return mix * predicted_gain(net, batch) + (1.0 - mix) * batch.rule_score(sc.SNAP_PRIOR)


def mixed_greedy_actions(batch: sc.SetCoverBatch, net: GainPredictor, mix: float = MIX) -> np.ndarray:
    """The greedy rule on ``mixed_score``: what the warm start demonstrates when the actor reads a gain
    predictor."""
    return sc.cell_actions(batch, sc.greedy_cells(batch, score=mixed_score(batch, net, mix)))
