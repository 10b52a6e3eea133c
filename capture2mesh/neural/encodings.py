"""Input encodings: a multi-resolution grid (dense where it fits, hashed above) and frequencies."""

from __future__ import annotations

import math

import torch
from torch import nn

from capture2mesh.neural.config import GridConfig
from capture2mesh.neural.native import grid as native_grid
from capture2mesh.neural.native import library as native

_PRIMES = (1, 2654435761, 805459861)  # instant-ngp's spatial hash


class GridEncoding(nn.Module):
    """Trilinearly interpolated feature grids at geometrically spaced resolutions over [0, 1]³."""

    def __init__(self, config: GridConfig):
        super().__init__()
        self.config = config
        table = 2 ** config.log2_table
        growth = math.exp(math.log(config.max_resolution / config.base_resolution) / max(config.levels - 1, 1))
        self.resolutions = [int(round(config.base_resolution * growth ** level)) for level in range(config.levels)]
        sizes = [min(table, (r + 1) ** 3) for r in self.resolutions]
        self.register_buffer("offsets", torch.tensor([0] + sizes[:-1]).cumsum(0), persistent=False)
        self.register_buffer("sizes", torch.tensor(sizes), persistent=False)
        self.register_buffer("dense", torch.tensor([(r + 1) ** 3 <= table for r in self.resolutions]), persistent=False)
        self.register_buffer("scales", torch.tensor(self.resolutions, dtype=torch.float32), persistent=False)
        self.table = nn.Parameter(torch.empty(sum(sizes), config.features).uniform_(-1e-4, 1e-4))
        corners = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
        self.register_buffer("corners", corners, persistent=False)
        self.output_dim = config.levels * config.features
        self._meta: native_grid.GridMeta | None = None
        self.active_levels = config.levels
        """Levels above this output zeros (coarse-to-fine training); set by the training loop."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (N, 3) in [0, 1) → (N, levels × features)."""
        if self.serves_natively(x):
            encoded = native_grid.GridFunction.apply(x, self.table, native.load(), self._native_meta())
        else:
            encoded = self.torch_forward(x)
        if self.active_levels < self.config.levels:
            encoded = encoded * self._active_mask(x.device).to(encoded.dtype)
        return encoded

    def serves_natively(self, x: torch.Tensor) -> bool:
        """Whether the compiled kernel computes this encoding (CPU, float32, x without gradient)."""
        return (self.config.native and x.device.type == "cpu" and not x.requires_grad and x.dtype == torch.float32
                and native.load() is not None)

    def with_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoding (N × levels·features) and its exact Jacobian in x (N × levels·features × 3),
        from the compiled kernel (see `serves_natively`; autograd gives it elsewhere), both
        differentiable in the table."""
        encoded, jacobian = native_grid.GridWithJacobian.apply(x, self.table, native.load(), self._native_meta())
        if self.active_levels < self.config.levels:
            mask = self._active_mask(x.device).to(encoded.dtype)
            encoded, jacobian = encoded * mask, jacobian * mask[:, None]
        return encoded, jacobian

    def jacobian_transpose(self, jacobian: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Jᵀ s per point (N × 3) for `with_jacobian`'s J: differentiable in both."""
        return native_grid.JacobianTransposeProduct.apply(jacobian, s, native.load())

    def _active_mask(self, device: torch.device) -> torch.Tensor:
        return (torch.arange(self.config.levels, device=device) < self.active_levels).repeat_interleave(
            self.config.features)

    @property
    def finest_active_resolution(self) -> int:
        return self.resolutions[max(0, min(self.active_levels, self.config.levels) - 1)]

    def _native_meta(self) -> native_grid.GridMeta:
        if self._meta is None:
            self._meta = native_grid.GridMeta(self.resolutions, self.offsets.tolist(), self.sizes.tolist(),
                                              self.dense.tolist(), self.config.features)
        return self._meta

    def torch_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The pure-PyTorch path: any device, differentiable in x and the table (double backward too)."""
        scaled = x[:, None, :] * self.scales[None, :, None]  # N, L, 3
        base = scaled.floor().long()
        frac = scaled - base
        corner = base[:, :, None, :] + self.corners[None, None]  # N, L, 8, 3
        resolution = self.scales.long()[None, :, None] + 1
        dense_index = corner[..., 0] + resolution * (corner[..., 1] + resolution * corner[..., 2])
        hashed = (corner[..., 0] * _PRIMES[0]) ^ (corner[..., 1] * _PRIMES[1]) ^ (corner[..., 2] * _PRIMES[2])
        index = torch.where(self.dense[None, :, None], dense_index, hashed)
        index = index % self.sizes[None, :, None] + self.offsets[None, :, None]
        w = torch.where(self.corners[None, None].bool(), frac[:, :, None, :], 1 - frac[:, :, None, :]).prod(-1)
        features = self.table[index]  # N, L, 8, F
        return (features * w[..., None]).sum(2).reshape(len(x), -1)


class FrequencyEncoding(nn.Module):
    """x ↦ (x, sin(2^k x), cos(2^k x)) for k < frequencies (NeRF's positional encoding)."""

    def __init__(self, frequencies: int, include_input: bool = True):
        super().__init__()
        self.register_buffer("bands", 2.0 ** torch.arange(frequencies), persistent=False)
        self.include_input = include_input
        self.output_dim = 3 * (2 * frequencies + int(include_input))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        angles = x[..., None] * self.bands  # N, 3, F
        parts = [torch.sin(angles).flatten(1), torch.cos(angles).flatten(1)]
        return torch.cat(([x] if self.include_input else []) + parts, dim=-1)
