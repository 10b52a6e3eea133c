"""The fields: SDF f(x) with a geometry feature, colour g(x, d, n, feature), variance, background."""

from __future__ import annotations

import math

import torch
from torch import nn

from capture2mesh.neural import repeatable
from capture2mesh.neural.config import FieldConfig
from capture2mesh.neural.encodings import FrequencyEncoding, GridEncoding
from capture2mesh.neural.relu_mlp import relu_mlp, relu_mlp_with_slope


def mlp(inputs: int, hidden: int, layers: int, outputs: int, activation: str = "softplus") -> nn.Sequential:
    modules: list[nn.Module] = []
    width = inputs
    for _ in range(layers):
        modules += [nn.Linear(width, hidden), repeatable.Softplus(beta=100) if activation == "softplus" else nn.ReLU()]
        width = hidden
    modules.append(nn.Linear(width, outputs))
    return nn.Sequential(*modules)


_TETRAHEDRON = torch.tensor([[1.0, -1.0, -1.0], [-1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, 1.0, 1.0]])


class SDFField(nn.Module):
    """f(x) = |x| − r₀ + MLP(encoding(x)): starts as a sphere (geometric initialisation) and learns
    the residual; returns the signed distance and a feature vector for the colour network."""

    def __init__(self, config: FieldConfig):
        super().__init__()
        self.config = config
        if config.backbone in ("ngp", "neuralangelo"):
            self.encoding: nn.Module = GridEncoding(config.grid)
            inputs, hidden, layers = 3 + self.encoding.output_dim, config.hidden, config.sdf_layers
        else:  # NeuS: 8×256 on a 6-frequency positional encoding
            self.encoding = FrequencyEncoding(config.frequencies)
            inputs, hidden, layers = self.encoding.output_dim, 256, 8
        self.net = mlp(inputs, hidden, layers, 1 + config.geo_features, config.activation)
        with torch.no_grad():  # a small residual at start: the sphere dominates
            self.net[-1].weight.mul_(0.01)
            self.net[-1].bias.zero_()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.config.backbone in ("ngp", "neuralangelo"):
            encoded = torch.cat([x, self.encoding(((x + 1) / 2).clamp(0, 1 - 1e-6))], dim=-1)
        else:
            encoded = self.encoding(x)
        out = relu_mlp(self.net, encoded,
                       self.config.grid.native)  # compiled where it can be: coarse samples, extraction
        sdf = out[:, 0] + x.norm(dim=-1) - self.config.init_radius
        return sdf, out[:, 1:]

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward(x)[0]

    def sdf_first_order(self, x: torch.Tensor) -> torch.Tensor:
        """f(x) for a loss's first-order gradients: in the parameters at x, and in x as ∇f(x) (held
        fixed: f + (x − x̄)·∇f has f's value and both first derivatives). Where the compiled kernels
        serve (ngp, analytic, CPU), a point that needs a position gradient then runs on them, not on
        the PyTorch grid path's gathers and table-sized scatter."""
        if not x.requires_grad or self.config.backbone != "ngp" or self.config.gradient != "analytic" \
                or not self.encoding.serves_natively(x.detach()):
            return self.sdf(x)
        fixed = x.detach()
        gradient = self.with_gradient(fixed, create_graph=False)[2]
        return self.sdf(fixed) + ((x - fixed) * gradient).sum(-1)

    def with_gradient(self, x: torch.Tensor, create_graph: bool = True) -> tuple[torch.Tensor, torch.Tensor,
                                                                                 torch.Tensor]:
        """SDF, feature and ∇f; `create_graph` keeps ∇f differentiable (for the eikonal term)."""
        sdf, feature, gradient, _ = self.with_derivatives(x, create_graph)
        return sdf, feature, gradient

    def with_derivatives(self, x: torch.Tensor, create_graph: bool = True):
        """SDF, feature, ∇f and (numerical gradients only, else None) the Laplacian Δf."""
        if self.config.gradient == "numerical" or self.config.backbone == "neuralangelo":
            return self._numerical(x, create_graph)
        if self.config.backbone == "ngp" and not x.requires_grad:
            derivatives = self._analytic_native(x, create_graph)
            if derivatives is not None:
                return derivatives
        with torch.enable_grad():
            x = x if x.requires_grad else x.detach().requires_grad_(True)
            sdf, feature = self.forward(x)
            gradient = torch.autograd.grad(sdf.sum(), x, create_graph=create_graph)[0]
        return sdf, feature, gradient, None

    def _analytic_native(self, x: torch.Tensor, create_graph: bool):
        """Exact ∇f with the grid's Jacobian J from the compiled kernel, by the chain rule:
        ∇f = ∂MLP/∂x + ½ Jᵀ ∂MLP/∂encoding (grid coordinates are (x + 1)/2) + x/|x|.
        The eikonal term differentiates the MLP's input gradient once more: for ReLU inside
        relu_mlp's single node, else by autograd's double backward. None where the kernel cannot
        serve."""
        grid_x = ((x + 1) / 2).clamp(0, 1 - 1e-6)
        if not self.encoding.serves_natively(grid_x):
            return None
        with torch.enable_grad():
            encoded, jacobian = self.encoding.with_jacobian(grid_x)
            net_input = torch.cat([x, encoded], dim=-1)
            if self.config.activation == "relu":  # ∂MLP/∂input and its backward in one node, no double backward
                out, slope = relu_mlp_with_slope(self.net, net_input)
            else:
                if not net_input.requires_grad:
                    net_input.requires_grad_(True)
                out = self.net(net_input)
                slope = torch.autograd.grad(out[:, 0].sum(), net_input, create_graph=create_graph)[0]
            grid_share = self.encoding.jacobian_transpose(jacobian, slope[:, 3:])
        radial = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        gradient = slope[:, :3] + 0.5 * grid_share + radial
        sdf, feature = out[:, 0] + x.norm(dim=-1) - self.config.init_radius, out[:, 1:]
        if not create_graph:
            sdf, feature, gradient = sdf.detach(), feature.detach(), gradient.detach()
        return sdf, feature, gradient, None

    def _numerical(self, x: torch.Tensor, create_graph: bool):
        """Tetrahedron taps v_k (Σ v_k = 0, Σ v_k v_kᵀ = 4 I): ∇f ≈ Σ v_k f(x + h v_k) / 4h and
        Σ f(x + h v_k) ≈ 4 f(x) + 2h² Δf, from the Taylor expansion to second order. The gradient is
        first-order accurate (error h · the Hessian's off-diagonal, as Σ v_x v_y v_z = 4): at one
        finest cell that is below 1 % on surfaces whose radius of curvature exceeds a cell."""
        finest = (self.encoding.finest_active_resolution if self.config.backbone == "neuralangelo"
                  else self.config.grid.max_resolution)  # Neuralangelo: the step follows the active levels
        step = self.config.numerical_step or 2.0 / finest
        with_laplacian = self.config.laplacian or self.config.backbone == "neuralangelo"
        taps = _TETRAHEDRON.to(x.device)
        count = len(x)
        with torch.set_grad_enabled(create_graph and torch.is_grad_enabled()):
            x = x.detach()
            tapped = (x[:, None, :] + step * taps[None]).reshape(-1, 3)
            centre = [x] if with_laplacian else []
            sdf_all, feature_all = self.forward(torch.cat(centre + [tapped]))
            tap_sdf = sdf_all[-4 * count:].reshape(count, 4)
            gradient = (tap_sdf[..., None] * taps).sum(1) / (4 * step)
            if with_laplacian:
                sdf, feature = sdf_all[:count], feature_all[:count]
                laplacian = (tap_sdf.sum(1) - 4 * sdf) / (2 * step * step)
            else:
                sdf, feature, laplacian = tap_sdf.mean(1), feature_all.reshape(count, 4, -1).mean(1), None
        return sdf, feature, gradient, laplacian


class ColorField(nn.Module):
    """g(x, d, n, feature) → linear RGB in [0, 1] (IDR/NeuS colour network, small for speed; ReLU as
    NeuS's: no derivative of it in x is ever taken, so softplus would only cost exp and log).
    With bfloat16 precision the hidden layers run in bfloat16 and the output layer in float32: a
    bfloat16 logit keeps only 3 significant digits, visibly coarser than 8-bit colour."""

    def __init__(self, config: FieldConfig):
        super().__init__()
        self.view_encoding = FrequencyEncoding(config.view_frequencies)
        inputs = 3 + self.view_encoding.output_dim + 3 + config.geo_features
        self.net = mlp(inputs, config.hidden, config.color_layers, 3, "relu")
        self.bfloat16 = config.color_precision == "bfloat16"

    def forward(self, x, directions: torch.Tensor | None, normals, features,
                view: torch.Tensor | None = None) -> torch.Tensor:
        """`view`: the directions already encoded, in their place (the renderer encodes each ray's
        direction once, not once per sample)."""
        inputs = torch.cat([x, self.view_encoding(directions) if view is None else view, normals, features], -1)
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.bfloat16):
            hidden = self.net[:-1](inputs)
        return repeatable.sigmoid(self.net[-1](hidden.float()))


class Variance(nn.Module):
    """inv_s = exp(10 v), v initialised at 0.3 (inv_s ≈ 20), as NeuS."""

    def __init__(self, initial: float = 0.3):
        super().__init__()
        self.v = nn.Parameter(torch.tensor(initial))
        self.initial_inv_s = math.exp(10.0 * initial)

    def inv_s(self) -> torch.Tensor:
        return torch.exp(10.0 * self.v).clamp(1e-6, 1e6)


class BackgroundField(nn.Module):
    """NeRF++ outside the unit sphere: a point x is encoded as (x/|x|, 1/|x|); → density, colour (ReLU MLP)."""

    def __init__(self, config: FieldConfig):
        super().__init__()
        self.position_encoding = FrequencyEncoding(6)
        self.view_encoding = FrequencyEncoding(config.view_frequencies)
        inputs = 4 + (self.position_encoding.output_dim - 3) + self.view_encoding.output_dim
        self.net = mlp(inputs, config.background_hidden, 2, 4, "relu")

    def forward(self, x: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Density and colour at points x (N × 3) seen along `directions`: N × 3, one per point, or
        R × 3 for points given ray by ray (N = R·k). The first layer is linear in its inputs, so the
        direction's share of it is taken once per ray and added to each of the ray's samples."""
        radius = x.norm(dim=-1, keepdim=True).clamp_min(1.0)
        on_sphere = x / radius
        position = torch.cat([on_sphere, 1.0 / radius, self.position_encoding(on_sphere)[:, 3:]], dim=-1)
        first, split = self.net[0], position.shape[1]  # the first layer's inputs: position, then view
        view = nn.functional.linear(self.view_encoding(directions), first.weight[:, split:])  # R × hidden
        hidden = nn.functional.linear(position, first.weight[:, :split], first.bias)
        width = hidden.shape[1]
        hidden = (hidden.reshape(len(view), len(x) // max(len(view), 1), width) + view[:, None]).reshape(len(x), width)
        out = self.net[1:](hidden)
        return repeatable.softplus(out[:, 0]), repeatable.sigmoid(out[:, 1:])


class Fields(nn.Module):
    """Everything that is optimized, in one module (one state dict, one device move)."""

    def __init__(self, config: FieldConfig):
        super().__init__()
        self.sdf = SDFField(config)
        self.color = ColorField(config)
        self.variance = Variance()
        self.background = BackgroundField(config)
