"""The CPU grid-encoding kernels (grid.c, built and loaded by native/library.py) as autograd
functions: the encoding, whose backward gives the table's gradient, and the encoding with its
Jacobian in x (for the grid's share of ∇f)."""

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


def _keep_for_backward(ctx, x: torch.Tensor, table: torch.Tensor, kernel: Kernels,
                       meta: GridMeta) -> tuple[torch.Tensor, torch.Tensor]:
    """x and the table as the kernels read them (contiguous float32, detached); x, the kernels,
    the layout and the table's row count kept for the table's gradient."""
    x, table = x.detach().contiguous().float(), table.detach().contiguous()
    ctx.save_for_backward(x)
    ctx.kernel, ctx.meta, ctx.rows = kernel, meta, len(table)
    return x, table


class GridFunction(torch.autograd.Function):
    """encoding(x; table), differentiable in the table only (x must not require grad)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, kernel: Kernels, meta: GridMeta) -> torch.Tensor:
        x, table = _keep_for_backward(ctx, x, table, kernel, meta)
        return kernel.grid_forward(x, table, meta)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        return None, ctx.kernel.grid_backward(x, grad_out.contiguous().float(), ctx.meta, ctx.rows), None, None


class GridWithJacobian(torch.autograd.Function):
    """(encoding(x; table), its Jacobian J in x: N × L·F × 3), both linear in the table and
    differentiable in it, not in x. With s = ∂MLP/∂encoding, Jᵀ s is the grid's share of ∇f; one
    backward pass then gives the table the gradients of both outputs."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, kernel: Kernels,
                meta: GridMeta) -> tuple[torch.Tensor, torch.Tensor]:
        x, table = _keep_for_backward(ctx, x, table, kernel, meta)
        return kernel.grid_forward_jacobian(x, table, meta)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor, grad_jacobian: torch.Tensor):
        (x,) = ctx.saved_tensors
        grad_table = ctx.kernel.grid_backward_jacobian(x, grad_out.contiguous().float(),
                                                       grad_jacobian.contiguous().float(), ctx.meta, ctx.rows)
        return None, grad_table, None, None


class JacobianTransposeProduct(torch.autograd.Function):
    """Jᵀ s per point (N × 3) for GridWithJacobian's J (N × W × 3) and s (N × W, rows may be a view
    of wider ones): one pass each way, where broadcasting ops made four tensors of J's size."""

    @staticmethod
    def forward(ctx, jacobian: torch.Tensor, s: torch.Tensor, kernel: Kernels) -> torch.Tensor:
        jacobian, s = jacobian.detach().contiguous(), s.detach()
        if s.stride(1) != 1:
            s = s.contiguous()
        ctx.save_for_backward(jacobian, s)
        ctx.kernel = kernel
        return kernel.jacobian_apply(jacobian, s)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        jacobian, s = ctx.saved_tensors
        grad_jacobian, grad_s = ctx.kernel.jacobian_apply_backward(jacobian, s, grad.contiguous().float())
        return grad_jacobian, grad_s, None
