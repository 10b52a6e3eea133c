from __future__ import annotations

import pytest
import torch

from capture2mesh.neural.fields import mlp
from capture2mesh.neural.native import library as native
from capture2mesh.neural.relu_mlp import relu_mlp, relu_mlp_with_slope


def _node_name(tensor: torch.Tensor) -> str:
    return type(tensor.grad_fn).__name__


@pytest.mark.parametrize("inputs, hidden, layers, outputs, compiled", [
    (7, 16, 1, 5, True),     # mlp.c, its general shapes
    (19, 64, 1, 16, True),   # mlp.c, the specialised preview SDF network
    (7, 16, 1, 5, False),    # the PyTorch node (no compiler)
    (7, 16, 3, 5, False),    # the PyTorch node (three hidden layers: mlp.c takes one)
])
def test_the_single_node_gives_autograds_outputs_slope_and_second_order_gradients(
        inputs, hidden, layers, outputs, compiled, monkeypatch):
    if compiled:
        assert native.load() is not None, native.load_error()
    elif layers == 1:
        monkeypatch.setattr(native, "load", lambda: None)
    torch.manual_seed(0)
    net = mlp(inputs, hidden, layers, outputs, "relu")
    z = torch.randn(1001, inputs)  # not a multiple of mlp.c's blocks of 8 points
    upstream_out, upstream_slope = torch.randn(len(z), outputs), torch.randn(len(z), inputs)

    reference_input = z.clone().requires_grad_(True)
    reference_out = net(reference_input)
    reference_slope = torch.autograd.grad(reference_out[:, 0].sum(), reference_input, create_graph=True)[0]
    reference = torch.autograd.grad((reference_out * upstream_out).sum() + (reference_slope * upstream_slope).sum(),
                                    [reference_input, *net.parameters()])

    fused_input = z.clone().requires_grad_(True)
    out, slope = relu_mlp_with_slope(net, fused_input)
    assert _node_name(out) == ("NativeReluMLPWithSlopeBackward" if compiled else "ReluMLPWithSlopeBackward")
    fused = torch.autograd.grad((out * upstream_out).sum() + (slope * upstream_slope).sum(),
                                [fused_input, *net.parameters()])

    torch.testing.assert_close(out, reference_out)
    torch.testing.assert_close(slope, reference_slope)
    for mine, theirs in zip(fused, reference):  # the input's gradient, then every weight and bias
        torch.testing.assert_close(mine, theirs, atol=1e-5, rtol=1e-4)


def test_the_compiled_node_repeats_itself_to_the_bit_on_any_thread_count_and_skips_an_unwanted_input_gradient():
    assert native.load() is not None, native.load_error()
    torch.manual_seed(1)
    net = mlp(19, 64, 1, 16, "relu")
    z = torch.randn(4099, 19)  # no gradient wanted in z: the weights' gradients only
    runs, threads = [], torch.get_num_threads()
    try:
        for count in (1, 1, 2, 3):  # the weight gradients' partial sums must not follow the threads
            torch.set_num_threads(count)
            out, slope = relu_mlp_with_slope(net, z)
            runs.append(torch.autograd.grad((out.square().sum() + slope.square().sum()) / len(z),
                                            list(net.parameters())))
    finally:
        torch.set_num_threads(threads)
    for other in runs[1:]:
        for first, second in zip(runs[0], other):
            assert torch.equal(first, second)
    assert all(g.abs().sum() > 0 for g in runs[0])


def test_the_compiled_forward_without_gradients_equals_the_module():
    assert native.load() is not None, native.load_error()
    torch.manual_seed(2)
    net = mlp(19, 64, 1, 16, "relu")
    z = torch.randn(3000, 19)
    with torch.no_grad():
        torch.testing.assert_close(relu_mlp(net, z), net(z))
    with_grad = relu_mlp(net, z)  # gradients wanted: the module itself runs, differentiable
    assert with_grad.requires_grad and _node_name(with_grad) == "AddmmBackward0"
    softplus = mlp(19, 64, 1, 16, "softplus")
    with torch.no_grad():
        torch.testing.assert_close(relu_mlp(softplus, z), softplus(z))  # not a ReLU network: the module


def test_the_grid_configs_native_switch_keeps_the_forward_off_the_compiled_kernels(monkeypatch):
    from capture2mesh.neural.config import FieldConfig, GridConfig
    from capture2mesh.neural.fields import SDFField

    def refuse():
        raise AssertionError("the compiled kernels were asked for")

    monkeypatch.setattr(native, "load", refuse)
    field = SDFField(FieldConfig(activation="relu", grid=GridConfig(levels=4, log2_table=12, native=False)))
    with torch.no_grad():
        assert field.sdf(torch.rand(100, 3) - 0.5).shape == (100,)


@pytest.mark.parametrize("inputs, hidden, outputs, taken", [
    (19, 64, 16, True), (64, 256, 64, True), (7, 8, 1, True),
    (19, 60, 16, False),   # hidden not a multiple of 8
    (19, 264, 16, False),  # hidden past 256
    (67, 64, 3, False),    # inputs past 64 (the colour network's)
    (19, 64, 65, False),   # outputs past 64
])
def test_a_network_mlp_c_does_not_take_runs_in_pytorch(inputs, hidden, outputs, taken):
    kernels = native.load()
    assert kernels is not None, native.load_error()
    assert kernels.takes_mlp(inputs, hidden, outputs) == taken
    net = mlp(inputs, hidden, 1, outputs, "relu")
    out, _ = relu_mlp_with_slope(net, torch.randn(9, inputs).requires_grad_(True))
    assert _node_name(out) == ("NativeReluMLPWithSlopeBackward" if taken else "ReluMLPWithSlopeBackward")
