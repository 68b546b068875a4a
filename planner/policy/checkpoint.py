"""Training checkpoints an interruption cannot break: each file is written beside its place, synced, and moved over
it, so a run stopped at any moment (a killed job, a machine shut down) resumes from the last whole checkpoint.

A set-cover run's replay buffer is ~1 GB: written in place, it stays half-written for the second or so the
write takes, and ``--resume`` would then fail on it or load a truncated buffer."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def write_atomic(path: str | Path, write: Callable[[IO[bytes]], Any]) -> None:
    """``write(f)`` into a hidden file beside ``path``, then that file replaces ``path`` (``os.replace``: the old
    file or the new one, never a part); if ``write`` raises, ``path`` is untouched and the part removed."""
    path = Path(path)
    part = path.with_name(f".{path.name}.part")
    try:
        with part.open("wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, path)
    except BaseException:
        part.unlink(missing_ok=True)
        raise


def save_checkpoint(model: Any, ckpt: str | Path) -> None:
    """An SB3 off-policy model's ``ckpt/model.zip`` and ``ckpt/replay.pkl`` (what ``SAC.load`` and
    ``load_replay_buffer`` resume from), each written atomically."""
    ckpt = Path(ckpt)
    ckpt.mkdir(parents=True, exist_ok=True)
    write_atomic(ckpt / "replay.pkl", model.save_replay_buffer)
    write_atomic(ckpt / "model.zip", model.save)


def save_actor(model: Any, out: str | Path, meta: dict) -> None:
    """What a flight loads: the actor's weights (``out/policy.pt``, the critic left out) and ``meta``
    (``out/policy.json``), each written atomically."""
    import torch

    out = Path(out)
    state = {k: v for k, v in model.policy.state_dict().items() if k.startswith("actor.")}
    write_atomic(out / "policy.pt", lambda f: torch.save(state, f))
    write_atomic(out / "policy.json", lambda f: f.write((json.dumps(meta, indent=2, default=str) + "\n").encode()))
