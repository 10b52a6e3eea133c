from __future__ import annotations

import pytest
import torch

from capture2mesh.neural.fields import mlp
from capture2mesh.neural.relu_mlp import relu_mlp_with_slope


@pytest.mark.parametrize("layers", [1, 3])
def test_the_single_node_gives_autograds_outputs_slope_and_second_order_gradients(layers):
    torch.manual_seed(0)
    net = mlp(7, 16, layers, 5, "relu")
    z = torch.randn(500, 7)
    upstream_out, upstream_slope = torch.randn(500, 5), torch.randn(500, 7)

    reference_input = z.clone().requires_grad_(True)
    reference_out = net(reference_input)
    reference_slope = torch.autograd.grad(reference_out[:, 0].sum(), reference_input, create_graph=True)[0]
    reference = torch.autograd.grad((reference_out * upstream_out).sum() + (reference_slope * upstream_slope).sum(),
                                    [reference_input, *net.parameters()])

    fused_input = z.clone().requires_grad_(True)
    out, slope = relu_mlp_with_slope(net, fused_input)
    fused = torch.autograd.grad((out * upstream_out).sum() + (slope * upstream_slope).sum(),
                                [fused_input, *net.parameters()])

    torch.testing.assert_close(out, reference_out)
    torch.testing.assert_close(slope, reference_slope)
    for mine, theirs in zip(fused, reference):  # the input's gradient, then every weight and bias
        torch.testing.assert_close(mine, theirs, atol=1e-5, rtol=1e-4)
