"""The CPU grid-encoding kernels (grid.c, built and loaded by native/library.py) as autograd
functions: the encoding, whose backward gives the table's gradient, and the encoding's Jacobian
applied to a vector (the grid's share of ∇f)."""

from __future__ import annotations

import torch

from capture2mesh.neural.native.library import Kernels


class GridMeta:
    """The per-level layout, as contiguous CPU tensors the kernel reads."""

    def __init__(self, resolutions: list[int], offsets: list[int], sizes: list[int], dense: list[bool], features: int):
        self.resolution = torch.tensor(resolutions, dtype=torch.int32)
        self.offset = torch.tensor(offsets, dtype=torch.int64)
        self.size = torch.tensor(sizes, dtype=torch.int64)
        self.dense = torch.tensor(dense, dtype=torch.uint8)
        self.levels, self.features = len(resolutions), features


class GridFunction(torch.autograd.Function):
    """encoding(x; table), differentiable in the table only (x must not require grad)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, kernel: Kernels, meta: GridMeta) -> torch.Tensor:
        x, table = x.detach().contiguous().float(), table.detach().contiguous()
        ctx.save_for_backward(x)
        ctx.kernel, ctx.meta, ctx.rows = kernel, meta, len(table)
        return kernel.grid_forward(x, table, meta)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        return None, ctx.kernel.grid_backward(x, grad_out.contiguous().float(), ctx.meta, ctx.rows), None, None


class GridInputGradient(torch.autograd.Function):
    """Jᵀ s for the encoding's Jacobian J in x (N × 3): differentiable in the table and in s, not
    in x. With s = ∂MLP/∂encoding this is the grid's share of ∇f, without storing J."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, s: torch.Tensor, kernel: Kernels,
                meta: GridMeta) -> torch.Tensor:
        x, table, s = x.detach().contiguous().float(), table.detach().contiguous(), s.detach().contiguous().float()
        ctx.save_for_backward(x, table, s)
        ctx.kernel, ctx.meta = kernel, meta
        return kernel.grid_input_gradient(x, table, meta, s)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        x, table, s = ctx.saved_tensors
        grad_table, grad_s = ctx.kernel.grid_input_gradient_backward(x, table, ctx.meta, s, grad.contiguous().float())
        return None, grad_table, grad_s, None, None
