"""One behaviour-cloning update (MSE, Adam) written out by hand: bit for bit what autograd and
`torch.optim.Adam(fused=True)` compute, in about half their time (results/BENCH.md).

On a 28-128-128-4 network with one sample, most of an eager update is framework overhead: autograd
records and replays a graph of ~15 nodes, and `Adam.step` groups tensors and runs hooks around a
kernel that takes a fraction of it. `update` calls the ops autograd's own backward formulas call
(`addmm` forward; `mse_loss_backward`, `mm` of the same operands in the same layout, `elu_backward`
and a bias sum over the batch backward), then the same fused Adam kernel on the optimizer's own
state, so the stored runs, the checkpoints and the optimizer's `state_dict` are those of the
autograd path (tests/test_reactive_bc.py steps both side by side).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from algorithms.bc_policy import ReactiveNet

_ONE = torch.tensor(1.0)
_MEAN = 1  # torch's Reduction::Mean


def update(net: ReactiveNet, head: str, x: torch.Tensor, target: torch.Tensor, opt: torch.optim.Optimizer) -> tuple[torch.Tensor, float]:
    """One Adam step on the MSE of `net(x, head)` against `target` (x: (inputs,) or (batch, inputs)).

    Trains the parameters `opt` holds: the head, and the feature layers unless they are frozen
    (not in `opt`). Returns (the output before the step, detached; the loss)."""
    first: nn.Linear = net.features[0]  # type: ignore[assignment]
    second: nn.Linear = net.features[2]  # type: ignore[assignment]
    out_layer: nn.Linear = net.heads[head]  # type: ignore[assignment]
    with torch.no_grad():
        x2 = x.view(1, -1) if x.dim() == 1 else x  # F.linear views a single sample as a batch of one
        a1 = torch.addmm(first.bias, x2, first.weight.t())
        h1 = F.elu(a1)
        a2 = torch.addmm(second.bias, h1, second.weight.t())
        h2 = F.elu(a2)
        o = torch.addmm(out_layer.bias, h2, out_layer.weight.t())
        out = o.view(-1) if x.dim() == 1 else o
        loss = F.mse_loss(out, target)
        g3 = torch.ops.aten.mse_loss_backward(_ONE, out, target, _MEAN).view(o.shape)
        grads = {out_layer.weight: g3.t().mm(h2), out_layer.bias: g3.sum(0)}
        if _holds(opt, first.weight):
            g2 = torch.ops.aten.elu_backward(g3.mm(out_layer.weight), 1.0, 1, 1.0, False, a2)
            g1 = torch.ops.aten.elu_backward(g2.mm(second.weight), 1.0, 1, 1.0, False, a1)
            grads |= {second.weight: g2.t().mm(h1), second.bias: g2.sum(0), first.weight: g1.t().mm(x2), first.bias: g1.sum(0)}
    adam_step(opt, grads)
    return out, loss.item()


def _holds(opt: torch.optim.Optimizer, param: torch.Tensor) -> bool:
    return any(param is p for group in opt.param_groups for p in group["params"])


def adam_step(opt: torch.optim.Optimizer, grads: dict[torch.Tensor, torch.Tensor]) -> None:
    """`opt.step()` with these gradients (every parameter `opt` holds has one): for a plain
    `torch.optim.Adam(fused=True)` (the plugins'), the fused Adam kernel on the optimizer's state, as
    its `step` calls it. The first step of a fresh optimizer, and any other optimizer, go through
    `opt.step()` itself (the first creates the state)."""
    (group,) = opt.param_groups
    params = group["params"]
    fused = group.get("fused") and not (group["amsgrad"] or group["maximize"] or group.get("decoupled_weight_decay"))
    if not fused or any(not opt.state[p] for p in params):
        for p in params:
            p.grad = grads[p]
        opt.step()
        for p in params:
            p.grad = None
        return
    state = [opt.state[p] for p in params]
    steps = [s["step"] for s in state]
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    torch._fused_adam_(
        params,
        [grads[p] for p in params],
        [s["exp_avg"] for s in state],
        [s["exp_avg_sq"] for s in state],
        [],
        steps,
        amsgrad=False,
        lr=group["lr"],
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        maximize=False,
        grad_scale=None,
        found_inf=None,
    )
