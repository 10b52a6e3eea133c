"""A ReLU MLP and the input gradient of its first output, in one autograd node.

The analytic ∇f needs ∂out₀/∂z, and the eikonal loss then differentiates that again. Autograd does
it as a double backward: it differentiates its own backward graph, with zero-filled full-width
gradients of out and many small ops. For ReLU layers the second derivative is zero, so the input
gradient is linear in the weights once the activation masks are known:

    v_L = m_L ⊙ w_o,0        v_k = m_k ⊙ (v_{k+1} W_{k+1})        ∂out₀/∂z = v_1 W_1

(m_k = [pre-activation of layer k > 0], w_o,0 the output layer's first row). This node computes
out and ∂out₀/∂z forward, and in backward the weights' gradients of both directly: one product per
factor, the masks applied with ReLU's own backward. Same values as autograd (tests compare them).

On the CPU a one-hidden-layer network (the ngp backbone's SDF network) runs in the compiled
native/mlp.c instead, point by point with nothing of the hidden width stored.
"""

from __future__ import annotations

import torch
from torch import nn

from capture2mesh.neural.native import library as native

_relu_backward = torch.ops.aten.threshold_backward  # g ⊙ [h > 0], one vectorised pass


class ReluMLPWithSlope(torch.autograd.Function):
    """(z, W_1, b_1, …, W_L, b_L, W_o, b_o) → (out, ∂out₀/∂z) for out = W_o relu(… relu(W_1 z + b_1)) + b_o."""

    @staticmethod
    def forward(ctx, z: torch.Tensor, *parameters: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        weights, biases = parameters[0::2], parameters[1::2]
        hidden = [z]  # hidden[k] = h_k, the output of layer k (h_0 = z)
        for weight, bias in zip(weights[:-1], biases[:-1]):
            hidden.append(torch.relu(torch.addmm(bias, hidden[-1], weight.t())))
        out = torch.addmm(biases[-1], hidden[-1], weights[-1].t())
        v = [_relu_backward(weights[-1][0].expand_as(hidden[-1]), hidden[-1], 0.0)]  # v_L
        for k in range(len(weights) - 2, 0, -1):  # v_k from v_{k+1}, k = L−1 … 1
            v.insert(0, _relu_backward(v[0] @ weights[k], hidden[k], 0.0))
        slope = v[0] @ weights[0]
        ctx.save_for_backward(*hidden, *v, *weights)
        ctx.layers = len(weights) - 1
        return out, slope

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor, grad_slope: torch.Tensor):
        layers = ctx.layers
        saved = ctx.saved_tensors
        hidden, v, weights = saved[:layers + 1], saved[layers + 1:2 * layers + 1], saved[2 * layers + 1:]
        grad_w = [None] * (layers + 1)
        # Through the slope chain (masks fixed): slope = v_1 W_1, v_k = m_k ⊙ (v_{k+1} W_{k+1}), v_L = m_L ⊙ w_o,0.
        upstream = grad_slope
        for k in range(layers):
            grad_w[k] = v[k].t() @ upstream
            upstream = _relu_backward(upstream @ weights[k].t(), hidden[k + 1], 0.0)
        grad_w[layers] = grad_out.t() @ hidden[layers]
        grad_w[layers][0] += upstream.sum(0)
        # Through out, as any backward pass.
        grad_b = [None] * (layers + 1)
        grad_b[layers] = grad_out.sum(0)
        grad_h = grad_out @ weights[layers]
        for k in range(layers - 1, -1, -1):
            grad_pre = _relu_backward(grad_h, hidden[k + 1], 0.0)
            grad_w[k] = torch.addmm(grad_w[k], grad_pre.t(), hidden[k])
            grad_b[k] = grad_pre.sum(0)
            grad_h = grad_pre @ weights[k] if (k or ctx.needs_input_grad[0]) else None
        return (grad_h, *[g for pair in zip(grad_w, grad_b) for g in pair])


class NativeReluMLPWithSlope(torch.autograd.Function):
    """ReluMLPWithSlope for one hidden layer, (z, W_1, b_1, W_o, b_o) → (out, ∂out₀/∂z), in mlp.c."""

    @staticmethod
    def forward(ctx, z: torch.Tensor, w1: torch.Tensor, b1: torch.Tensor, w2: torch.Tensor, b2: torch.Tensor,
                kernels: native.Kernels) -> tuple[torch.Tensor, torch.Tensor]:
        z, w1, b1, w2, b2 = (t.detach().contiguous() for t in (z, w1, b1, w2, b2))
        out, slope = kernels.relu_mlp_forward(z, w1, b1, w2, b2, with_slope=True)
        ctx.save_for_backward(z, w1, b1, w2)
        ctx.kernels = kernels
        return out, slope

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor, grad_slope: torch.Tensor):
        z, w1, b1, w2 = ctx.saved_tensors
        grads = ctx.kernels.relu_mlp_backward(z, w1, b1, w2, grad_out.contiguous(), grad_slope.contiguous(),
                                              with_input=ctx.needs_input_grad[0])
        return (*grads, None)


def _linears(net: nn.Sequential) -> list[nn.Linear]:
    return [module for module in net if isinstance(module, nn.Linear)]


def _native_kernels(net: nn.Sequential, z: torch.Tensor) -> native.Kernels | None:
    """mlp.c's kernels where they take this network and input: Linear, ReLU, Linear on CPU float32."""
    if z.device.type != "cpu" or z.dtype != torch.float32 or len(net) != 3 or not isinstance(net[1], nn.ReLU):
        return None
    kernels = native.load()
    first, last = net[0], net[2]
    if kernels is None or not kernels.takes_mlp(first.in_features, first.out_features, last.out_features):
        return None
    return kernels if first.weight.dtype == last.weight.dtype == torch.float32 else None


def relu_mlp_with_slope(net: nn.Sequential, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`net` (Linear, ReLU, …, Linear, as fields.mlp builds it) at z, and ∂net(z)₀/∂z."""
    parameters = [p for linear in _linears(net) for p in (linear.weight, linear.bias)]
    kernels = _native_kernels(net, z)
    if kernels is not None:
        return NativeReluMLPWithSlope.apply(z, *parameters, kernels)
    return ReluMLPWithSlope.apply(z, *parameters)


def relu_mlp(net: nn.Sequential, z: torch.Tensor, compiled: bool = True) -> torch.Tensor:
    """`net` at z; in mlp.c where it takes the network, no gradient is wanted (the coarse samples
    that place the fine ones, mesh extraction) and `compiled` allows it, else as the module runs."""
    kernels = _native_kernels(net, z) if compiled and not torch.is_grad_enabled() else None
    if kernels is None:
        return net(z)
    first, last = net[0], net[2]
    return kernels.relu_mlp_forward(z.contiguous(), first.weight.detach().contiguous(), first.bias.detach(),
                                    last.weight.detach().contiguous(), last.bias.detach(), with_slope=False)[0]
