from __future__ import annotations

from pathlib import Path

import pytest
import torch

from capture2mesh.neural.config import FieldConfig, GridConfig
from capture2mesh.neural.encodings import GridEncoding
from capture2mesh.neural.fields import SDFField
from capture2mesh.neural.native import library as native


def _encoding() -> GridEncoding:
    torch.manual_seed(0)
    encoding = GridEncoding(GridConfig(levels=6, features=2, log2_table=12, base_resolution=4, max_resolution=128))
    assert encoding.dense.any() and not encoding.dense.all()  # both index kinds are exercised
    with torch.no_grad():
        encoding.table.normal_()
    return encoding


def test_compiled_kernel_matches_the_pytorch_path_forward_and_backward():
    assert native.load() is not None, native.load_error()
    encoding = _encoding()
    x = torch.rand(20000, 3)
    upstream = torch.randn(len(x), encoding.output_dim)
    (encoding.torch_forward(x) * upstream).sum().backward()
    reference_grad, encoding.table.grad = encoding.table.grad.clone(), None
    compiled = encoding(x)
    torch.testing.assert_close(compiled, encoding.torch_forward(x).detach(), atol=1e-5, rtol=1e-5)
    (compiled * upstream).sum().backward()
    torch.testing.assert_close(encoding.table.grad, reference_grad, atol=1e-4, rtol=1e-4)


def test_the_compiled_jacobian_and_its_table_gradient_match_autograd():
    assert native.load() is not None, native.load_error()
    encoding = _encoding()
    x = torch.rand(3000, 3)
    up_encoded, up_jacobian = torch.randn(len(x), encoding.output_dim), torch.randn(len(x), encoding.output_dim, 3)
    s, up_share = torch.randn(len(x), encoding.output_dim), torch.randn(len(x), 3)

    reference_x = x.clone().requires_grad_(True)
    reference = encoding.torch_forward(reference_x)
    reference_jacobian = torch.stack([torch.autograd.grad(reference[:, w].sum(), reference_x, create_graph=True)[0]
                                      for w in range(encoding.output_dim)], 1)  # N × W × 3
    reference_share = (reference_jacobian * s[..., None]).sum(1)
    loss = ((reference * up_encoded).sum() + (reference_jacobian * up_jacobian).sum()
            + (reference_share * up_share).sum())
    reference_grad = torch.autograd.grad(loss, encoding.table)[0]

    encoded, jacobian = encoding.with_jacobian(x)
    s_compiled = s.clone().requires_grad_(True)
    share = encoding.jacobian_transpose(jacobian, s_compiled)
    torch.testing.assert_close(encoded, reference.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(jacobian, reference_jacobian.detach(), atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(share, reference_share.detach(), atol=1e-3, rtol=1e-4)
    grad_table, grad_s = torch.autograd.grad(
        (encoded * up_encoded).sum() + (jacobian * up_jacobian).sum() + (share * up_share).sum(),
        [encoding.table, s_compiled])
    torch.testing.assert_close(grad_table, reference_grad, atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(grad_s, (reference_jacobian * up_share[:, None, :]).sum(-1).detach(), atol=1e-3,
                               rtol=1e-4)


def test_positions_that_need_gradients_take_the_pytorch_path():
    encoding = _encoding()
    x = torch.rand(100, 3, requires_grad=True)
    gradient = torch.autograd.grad(encoding(x).sum(), x)[0]
    assert gradient.abs().sum() > 0


def test_without_a_compiler_the_encoding_falls_back_with_a_reason(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setenv("CAPTURE2MESH_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert native.load() is None and "no C compiler" in native.load_error()
    encoding = _encoding()
    x = torch.rand(500, 3)
    torch.testing.assert_close(encoding(x), encoding.torch_forward(x))


@pytest.mark.parametrize("laplacian", [False, True])
def test_numerical_derivatives_of_the_initial_sphere(laplacian):
    field = SDFField(FieldConfig(gradient="numerical", activation="relu", laplacian=laplacian,
                                 grid=GridConfig(levels=4, log2_table=12, max_resolution=256)))
    with torch.no_grad():
        field.net[-1].weight.zero_()  # exactly f(x) = |x| − r₀, whose Hessian entries are ≤ 1/|x|
    x = torch.randn(2000, 3)
    x = x / x.norm(dim=-1, keepdim=True) * torch.empty(2000, 1).uniform_(0.3, 0.9)
    sdf, _, gradient, laplace = field.with_derivatives(x)
    h = 2 / 256  # the default step: one finest cell
    # the taps' mean is off by h²Δf/2 = h²/|x|; the gradient by at most h·|H_offdiagonal|
    torch.testing.assert_close(sdf, x.norm(dim=-1) - 0.5, atol=1.2 * h * h / 0.3 if not laplacian else 1e-5, rtol=0)
    torch.testing.assert_close(gradient, x / x.norm(dim=-1, keepdim=True), atol=h / 0.3, rtol=0)
    if laplacian:
        torch.testing.assert_close(laplace, 2 / x.norm(dim=-1), atol=0.05, rtol=0.02)  # Δ|x| = 2/|x|
    else:
        assert laplace is None


def test_numerical_gradient_trains_the_grid_through_the_eikonal_term():
    field = SDFField(FieldConfig(gradient="numerical", activation="relu",
                                 grid=GridConfig(levels=4, log2_table=12, max_resolution=64)))
    _, _, gradient, _ = field.with_derivatives(torch.rand(256, 3) - 0.5)
    ((gradient.norm(dim=-1) - 1) ** 2).mean().backward()
    assert field.encoding.table.grad is not None and field.encoding.table.grad.abs().sum() > 0


def _random_field(activation: str, features: int = 2) -> SDFField:
    torch.manual_seed(1)
    field = SDFField(FieldConfig(gradient="analytic", activation=activation, grid=GridConfig(
        levels=5, features=features, log2_table=12, base_resolution=4, max_resolution=96)))
    with torch.no_grad():
        field.encoding.table.normal_(0, 0.5)
        field.net[-1].weight.normal_(0, 0.3)
    return field


@pytest.mark.parametrize("activation, features", [("relu", 2), ("softplus", 2), ("relu", 3)])
def test_native_analytic_gradient_equals_autograd_and_so_does_the_eikonal_backward(activation, features):
    field = _random_field(activation, features)  # 2 features: the kernels' specialised path; 3: the general one
    x = torch.rand(3000, 3) * 1.6 - 0.8
    native = field.with_derivatives(x)  # the kernel's Jacobian
    reference = field.with_derivatives(x.clone().requires_grad_(True))  # autograd, double backward
    torch.testing.assert_close(native[0], reference[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(native[2], reference[2], atol=1e-4, rtol=1e-4)
    grads = []
    for sdf, _, gradient, _ in (native, reference):
        field.zero_grad()
        (((gradient.norm(dim=-1) - 1) ** 2).mean() + sdf.abs().mean()).backward(retain_graph=True)
        grads.append((field.encoding.table.grad.clone(), field.net[0].weight.grad.clone()))
    torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-4, rtol=1e-3)
    torch.testing.assert_close(grads[0][1], grads[1][1], atol=1e-4, rtol=1e-3)


def test_the_first_order_sdf_gives_autograds_gradients_in_the_position_and_the_parameters():
    field = _random_field("relu")
    base = torch.rand(800, 3) * 1.6 - 0.8
    weights = torch.rand(len(base))
    results = []
    for first_order in (True, False):
        x = base.clone().requires_grad_(True)
        sdf = field.sdf_first_order(x) if first_order else field.sdf(x)  # the latter: the PyTorch grid path
        loss = (weights * sdf.abs()).sum()
        results.append((sdf.detach(), *torch.autograd.grad(loss, [x, field.encoding.table, field.net[0].weight])))
    for mine, theirs in zip(*results):  # f, ∂/∂x, the table's and the first layer's gradients
        torch.testing.assert_close(mine, theirs, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("anneal, sharpness", [(0.0, 20.0), (0.4, 300.0), (1.0, 5000.0)])
def test_compiled_rendering_weights_match_the_pytorch_path_forward_and_backward(anneal, sharpness):
    from capture2mesh.neural.rendering import rendering_weights

    assert native.load() is not None, native.load_error()
    generator = torch.Generator().manual_seed(2)
    rays, samples = 300, 37  # not a multiple of the kernel's 8-wide vectors
    t = torch.sort(torch.rand(rays, samples, generator=generator), -1).values * 2
    sdf = 1.0 - t + 0.1 * torch.randn(rays, samples, generator=generator)  # a surface crossed near t = 1
    directions = torch.nn.functional.normalize(torch.randn(rays, 3, generator=generator), dim=-1)
    gradients = torch.randn(rays, samples, 3, generator=generator)
    gradients[::2, ::3] = directions[::2, None] * 1.01  # ray–normal cosines just past the cos-anneal's kinks…
    gradients[1::2, ::3] = directions[1::2, None] * 0.99  # …and just before (at a kink itself rounding decides)
    gradients[::2, 1::3] = -directions[::2, None] * 0.01
    dists = torch.rand(rays, samples, generator=generator) * 0.1
    upstream = torch.randn(rays, samples, generator=generator)
    results = []
    for compiled in (True, False):
        f, g = sdf.reshape(-1).clone().requires_grad_(True), gradients.reshape(-1, 3).clone().requires_grad_(True)
        log_s = torch.tensor(sharpness).log().requires_grad_(True)
        weights = rendering_weights(f, g, directions, dists, log_s.exp(), anneal, native=compiled)
        results.append((weights.detach(), *torch.autograd.grad((weights * upstream).sum(), [f, g, log_s])))
    assert results[1][0].sum(-1).max() > 0.9  # the weights reach the surface: the comparison is not of zeros
    for mine, theirs in zip(*results):  # w, ∂/∂f, ∂/∂∇f, ∂/∂log s
        torch.testing.assert_close(mine, theirs, atol=2e-5 * theirs.abs().max().item(), rtol=1e-4)
    with torch.no_grad():  # no backward to keep anything for
        torch.testing.assert_close(rendering_weights(sdf.reshape(-1), gradients.reshape(-1, 3), directions, dists,
                                                     torch.tensor(sharpness), anneal), results[0][0])


def test_compiled_eikonal_term_matches_the_pytorch_path_forward_and_backward():
    from capture2mesh.neural.rendering import eikonal_loss

    gradients = torch.randn(50, 37, 3, generator=torch.Generator().manual_seed(4))
    gradients[0, 0] = 0.0  # |∇f| = 0: the norm's gradient is taken as 0 there, as PyTorch's
    results = []
    for compiled in (True, False):
        g = gradients.clone().requires_grad_(True)
        loss = eikonal_loss(g, native=compiled)
        results.append((loss.detach(), torch.autograd.grad(3.0 * loss, g)[0]))
    torch.testing.assert_close(results[0][0], results[1][0])
    torch.testing.assert_close(results[0][1], results[1][1])
    assert results[1][1].abs().max() > 0


def test_the_nearest_kernel_gives_ties_to_the_first_point():
    kernel = native.load()
    assert kernel is not None, native.load_error()
    b = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]] * 5)  # 15 points: each distance three times
    a = torch.tensor([[0.0, 0, 0], [0.0, 2, 0], [-2.0, 0, 0]])
    assert kernel.nearest_index(a, b).tolist() == [0, 1, 2]  # as torch.argmin


def test_the_kernel_cache_is_private_and_a_tampered_library_is_rebuilt(monkeypatch, tmp_path):
    folder = tmp_path / "native"
    folder.mkdir(mode=0o777)
    folder.chmod(0o777)
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setenv("CAPTURE2MESH_CACHE", str(tmp_path))
    assert native.load() is not None
    assert folder.stat().st_mode & 0o777 == 0o700
    (library,) = folder.glob("kernels-*.so")
    tampered = library.read_bytes()[:-64] + bytes(64)
    (tmp_path / "other.so").write_bytes(tampered)  # same name, other bytes: loaded, it could run anything
    (tmp_path / "other.so").replace(library)  # a new file: this process has the old one mapped
    monkeypatch.setattr(native, "_loaded", {})
    assert native.load() is not None and library.read_bytes() != tampered
    assert native.is_intact(library, native.library_key(native._compiler()[1]))


def test_the_kernel_key_holds_the_compiler():
    assert native.library_key(b"/usr/bin/gcc-12 gcc 12.2.0") != native.library_key(b"/usr/bin/clang clang 16.0.6")
    library = Path("kernels-0.so")
    assert not native.is_intact(library, native.library_key(b"cc"))  # no record: never trusted
