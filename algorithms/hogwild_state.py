"""A Hogwild run's snapshots and checkpoints (algorithms/hogwild.py): the shared weights and the shared
Adam's state as bytes for the workers' queue, copied back into the shared tensors when a stopped run
resumes, and the counters a resumed run continues from."""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from harness.plugin import RunContext


def snapshot(model: nn.Module, bonus: nn.Module | None, optimizer: torch.optim.Optimizer | None = None) -> bytes:
    """The weights of the policy and of the bonus's module (and the shared Adam's state, for a checkpoint)
    as bytes: a queue would pass tensors as shared-memory handles, which die with their worker."""
    state: dict[str, Any] = {"model": model.state_dict()}
    if bonus is not None:
        state["bonus"] = bonus.state_dict()
    if optimizer is not None:
        state["adam"] = [optimizer.state[p] for group in optimizer.param_groups for p in group["params"]]
    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def weights(blob: bytes) -> dict[str, Any]:
    return torch.load(io.BytesIO(blob), weights_only=True)


def restore(model: nn.Module, bonus: nn.Module | None, optimizer: torch.optim.Optimizer, saved: dict[str, Any]) -> None:
    """Copy a checkpoint's weights and Adam state into the shared tensors in place (they stay shared)."""
    model.load_state_dict(saved["model"])
    if bonus is not None:
        bonus.load_state_dict(saved["bonus"])
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if len(saved["adam"]) != len(params):
        raise ValueError(f"the checkpoint's optimiser holds {len(saved['adam'])} tensors' state, the model {len(params)}")
    for p, state in zip(params, saved["adam"], strict=True):
        for key, value in state.items():
            optimizer.state[p][key].copy_(value)


@dataclass(frozen=True)
class Resume:
    """Where a resumed run's training continues: the checkpoint of an evaluation point (`checkpoint_state`)."""

    state: dict[str, Any]  # weights, bonus and Adam state, as `snapshot` gave them
    step: int  # the shared step counter
    episodes: int  # training episodes finished
    resumed_at: tuple[int, ...]  # the step of every resume of the run, this one's last

    @property
    def streams(self) -> int:
        """Resumes so far: each gives the workers new env streams and sampling seeds (`worker`)."""
        return len(self.resumed_at)


def checkpoint_state(state: dict[str, Any], step: int, episodes: int, resumed_at: tuple[int, ...]) -> dict[str, Any]:
    """What a plugin passes to `ctx.checkpoint` at an evaluation point so that `resume_from` can continue."""
    return {"hogwild": {**state, "step": step, "episodes": episodes, "resumed_at": list(resumed_at)}}


def resume_from(ctx: RunContext) -> Resume | None:
    """The run's last evaluation-point checkpoint (`ctx.resume`), or None for a fresh run."""
    if ctx.resume is None:
        return None
    saved = dict(ctx.resume["hogwild"])
    step, episodes, earlier = int(saved.pop("step")), int(saved.pop("episodes")), saved.pop("resumed_at")
    return Resume(saved, step, episodes, (*map(int, earlier), step))
