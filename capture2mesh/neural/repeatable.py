"""Operations whose rounding does not depend on the thread count.

On the CPU a training step is the same, to the bit, on any number of threads only if every
operation in it is. Two kinds of PyTorch's CPU kernels are not:
- the sum of a large tensor (over ~32k elements) is split between the threads, so its rounding
  changes with their number;
- sigmoid and softplus round differently in their vectorized loop and in its scalar tail, and
  where the tail falls depends on how the elements are split between the threads.
The versions here sum in rows of a fixed length, each row whole on one thread, and compose sigmoid
and softplus from exp, log1p and division, which round alike on either path. On CUDA they are
torch's own fused kernels: the composed ones would cost several kernels and their saved tensors.
"""

from __future__ import annotations

import torch

ROW = 4096
"""Values per row of a sum: a training step's ~40k samples make about ten rows."""


def fixed_order_mean(values: torch.Tensor) -> torch.Tensor:
    """The mean of all of `values` (0 for none), differentiable, summed in a fixed order."""
    flat = values.reshape(-1)
    if len(flat) <= ROW:
        return flat.sum() / max(len(flat), 1)
    rows = torch.nn.functional.pad(flat, (0, (-len(flat)) % ROW)).view(-1, ROW)
    return rows.sum(1).sum() / len(flat)


def sigmoid(x: torch.Tensor) -> torch.Tensor:
    """1 / (1 + e^−x), x clamped to ±60: e^−x stays finite, so that the backward never meets 0 · ∞,
    and the value moves by under e^−60 ≈ 1e−26 (above 60 float32 rounds it to 1 anyway)."""
    if x.device.type != "cpu":
        return torch.sigmoid(x)
    return torch.reciprocal(1 + torch.exp(-x.clamp(-60.0, 60.0)))


def softplus(x: torch.Tensor, beta: float = 1.0, threshold: float = 20.0) -> torch.Tensor:
    """log(1 + e^βx) / β, and x itself where βx > threshold (as torch's softplus)."""
    if x.device.type != "cpu":
        return torch.nn.functional.softplus(x, beta, threshold)
    scaled = x * beta
    return torch.where(scaled > threshold, x, torch.log1p(torch.exp(scaled.clamp(max=threshold))) / beta)


class Softplus(torch.nn.Module):
    """`softplus` as a layer (for nn.Sequential)."""

    def __init__(self, beta: float = 1.0):
        super().__init__()
        self.beta = beta

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return softplus(x, self.beta)
