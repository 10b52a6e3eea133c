"""The CPU kernels of render.c (built and loaded by native/library.py) as autograd functions: NeuS's
rendering weights, differentiable in the SDF, its gradient and inv_s, and the eikonal term."""

from __future__ import annotations

import torch

from capture2mesh.neural.native.library import Kernels
from capture2mesh.neural.repeatable import fixed_order_mean


class NeusWeights(torch.autograd.Function):
    """w (rays × samples) from f (rays·samples), ∇f (rays·samples × 3), the rays' directions
    (rays × 3, constant), the sections' lengths (rays × samples, constant), inv_s (a 0-d tensor)
    and the cos-anneal factor (a float)."""

    @staticmethod
    def forward(ctx, sdf: torch.Tensor, gradients: torch.Tensor, directions: torch.Tensor, dists: torch.Tensor,
                inv_s: torch.Tensor, anneal: float, kernel: Kernels) -> torch.Tensor:
        inputs = [tensor.detach().contiguous() for tensor in (sdf, gradients, directions, dists)]
        sharpness = float(inv_s)
        weights, sigmoids = kernel.neus_weights_forward(*inputs, sharpness, anneal, keep=any(ctx.needs_input_grad))
        ctx.save_for_backward(*inputs, sigmoids)
        ctx.sharpness, ctx.anneal, ctx.kernel, ctx.sdf_shape = sharpness, anneal, kernel, sdf.shape
        return weights

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_weights: torch.Tensor):
        sdf, gradients, directions, dists, sigmoids = ctx.saved_tensors
        grad_sdf, grad_gradients, grad_inv_s = ctx.kernel.neus_weights_backward(
            sdf, gradients, directions, dists, ctx.sharpness, ctx.anneal, sigmoids, grad_weights.contiguous().float())
        return grad_sdf.reshape(ctx.sdf_shape), grad_gradients, None, None, grad_inv_s.sum(), None, None


class EikonalLoss(torch.autograd.Function):
    """Eq. 9, mean (|g| − 1)² over gradients N × 3."""

    @staticmethod
    def forward(ctx, gradients: torch.Tensor, kernel: Kernels) -> torch.Tensor:
        gradients = gradients.detach().contiguous()
        ctx.save_for_backward(gradients)
        ctx.kernel = kernel
        return fixed_order_mean(kernel.eikonal_forward(gradients))

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, upstream: torch.Tensor):
        (gradients,) = ctx.saved_tensors
        return ctx.kernel.eikonal_backward(gradients, float(upstream) / max(len(gradients), 1)), None


def serves(kernel: Kernels | None, sdf: torch.Tensor, gradients: torch.Tensor, directions: torch.Tensor,
           dists: torch.Tensor) -> bool:
    """Whether the kernel takes these: CPU float32, constant directions and lengths, few enough samples."""
    tensors = (sdf, gradients, directions, dists)
    return (kernel is not None and all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)
            and not directions.requires_grad and not dists.requires_grad and dists.shape[1] <= Kernels.MAX_SAMPLES)
