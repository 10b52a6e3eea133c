"""The CPU grid-encoding kernel (grid.c): compiled once per machine with the system's C compiler
into ~/.cache/capture2mesh (or $CAPTURE2MESH_CACHE), loaded with ctypes, wrapped as an autograd
function whose backward gives the table's gradient. Where no compiler is at hand, `load()` returns
None and the encoding uses its PyTorch path (same results, slower)."""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("grid.c")
FLAGS = ("-O3", "-fPIC", "-shared", "-fopenmp", "-std=c99")
TUNED = ("-march=native",)
"""Tried first: the kernels ran 10–20 % faster here with the CPU's own vector units. The library is cached
under this CPU's identity, so a cache shared with another CPU never loads it there."""
_lock = threading.Lock()
_loaded: dict[str, object] = {}


def _cache_dir() -> Path:
    root = os.environ.get("CAPTURE2MESH_CACHE") or Path.home() / ".cache" / "capture2mesh"
    return Path(root) / "native"


def _cpu_identity() -> bytes:
    """What -march=native compiles for: the CPU's model and feature flags (Linux), else its name."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "".join(sorted({l for l in lines if l.startswith(("model name", "flags"))})).encode()
    except OSError:
        return platform.processor().encode()


def _compile(library: Path) -> None:
    wanted = os.environ.get("CC")
    compiler = shutil.which(wanted) if wanted else (shutil.which("cc") or shutil.which("gcc"))
    if compiler is None:
        raise OSError(f"no C compiler found ({wanted or 'cc, gcc'})")
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        built = Path(scratch) / library.name
        try:
            subprocess.run([compiler, *FLAGS, *TUNED, str(SOURCE), "-o", str(built), "-lm"], check=True,
                           capture_output=True, text=True, timeout=120)
        except subprocess.CalledProcessError:  # a compiler that does not know -march=native
            subprocess.run([compiler, *FLAGS, str(SOURCE), "-o", str(built), "-lm"], check=True,
                           capture_output=True, text=True, timeout=120)
        os.replace(built, library)  # atomic: concurrent builders never load a half-written file


def load() -> "GridKernel | None":
    """The compiled kernel, or None (and the reason in `load_error()`) if it cannot be built."""
    with _lock:
        if "kernel" in _loaded or "error" in _loaded:
            return _loaded.get("kernel")  # type: ignore[return-value]
        digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(FLAGS + TUNED).encode() + platform.machine().encode()
                                + _cpu_identity())
        library = _cache_dir() / f"grid-{digest.hexdigest()[:16]}.so"
        try:
            if not library.exists():
                _compile(library)
            _loaded["kernel"] = GridKernel(ctypes.CDLL(str(library)))
        except (OSError, subprocess.SubprocessError) as error:
            _loaded["error"] = f"{type(error).__name__}: {getattr(error, 'stderr', '') or error}"
        return _loaded.get("kernel")  # type: ignore[return-value]


def load_error() -> str | None:
    return _loaded.get("error")  # type: ignore[return-value]


def _pointer(tensor: torch.Tensor) -> ctypes.c_void_p:
    return ctypes.c_void_p(tensor.data_ptr())


class GridKernel:
    def __init__(self, library: ctypes.CDLL):
        self._library = library
        pointer, size, count = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
        layout = [pointer, size, pointer, count, count, pointer, pointer, pointer, pointer]  # x, n, table, F, L, levels
        signatures = {
            "grid_forward": layout + [pointer, count],
            "grid_backward": layout + [pointer, count],
            "grid_input_gradient": layout + [pointer, pointer, count],
            "grid_input_gradient_backward": layout + [pointer, pointer, pointer, pointer, count],
        }
        signatures["grid_buffer_record"] = [pointer, pointer, pointer, size, size, count, pointer, pointer, pointer, pointer]
        for name, arguments in signatures.items():
            getattr(library, name).argtypes = arguments
            getattr(library, name).restype = None

    @staticmethod
    def _layout(meta: "GridMeta") -> tuple:
        return (meta.features, meta.levels, _pointer(meta.resolution), _pointer(meta.offset),
                _pointer(meta.size), _pointer(meta.dense))

    def forward(self, x: torch.Tensor, table: torch.Tensor, meta: "GridMeta") -> torch.Tensor:
        """The encoding, N × L·F."""
        out = torch.empty((len(x), meta.levels * meta.features), dtype=torch.float32)
        self._library.grid_forward(_pointer(x), len(x), _pointer(table), *self._layout(meta), _pointer(out),
                                   torch.get_num_threads())
        return out

    def backward(self, x: torch.Tensor, grad_out: torch.Tensor, meta: "GridMeta", rows: int) -> torch.Tensor:
        """The table's gradient, given the gradient of the encoding."""
        grad_table = torch.zeros(rows, meta.features, dtype=torch.float32)
        self._library.grid_backward(_pointer(x), len(x), _pointer(grad_out), *self._layout(meta),
                                    _pointer(grad_table), torch.get_num_threads())
        return grad_table

    def input_gradient(self, x: torch.Tensor, table: torch.Tensor, meta: "GridMeta", s: torch.Tensor) -> torch.Tensor:
        """Jᵀ s (N × 3), J the encoding's Jacobian in x."""
        out = torch.empty((len(x), 3), dtype=torch.float32)
        self._library.grid_input_gradient(_pointer(x), len(x), _pointer(table), *self._layout(meta), _pointer(s),
                                          _pointer(out), torch.get_num_threads())
        return out

    def input_gradient_backward(self, x: torch.Tensor, table: torch.Tensor, meta: "GridMeta", s: torch.Tensor,
                                grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gradients of Σ grad · Jᵀ s in the table and in s (= J grad)."""
        grad_table, grad_s = torch.zeros_like(table), torch.empty_like(s)
        self._library.grid_input_gradient_backward(
            _pointer(x), len(x), _pointer(table), *self._layout(meta), _pointer(s), _pointer(grad),
            _pointer(grad_s), _pointer(grad_table), torch.get_num_threads())
        return grad_table, grad_s


    def buffer_record(self, points: torch.Tensor, weights: torch.Tensor, sdf: torch.Tensor, samples_per_ray: int,
                      resolution: int, weight_sum: torch.Tensor, sdf_sum: torch.Tensor, hits: torch.Tensor,
                      ray_hits: torch.Tensor) -> None:
        """Adds each sample's weight, SDF and one hit to its cell's sums, and each ray one ray hit
        per cell it has samples in (hi_neus.GridBuffer.record): all CPU float32; points N × 3 ray
        by ray, weights and sdf N, the sums R³, contiguous."""
        self._library.grid_buffer_record(_pointer(points), _pointer(weights), _pointer(sdf), len(points),
                                         samples_per_ray, resolution, _pointer(weight_sum), _pointer(sdf_sum),
                                         _pointer(hits), _pointer(ray_hits))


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
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, kernel: GridKernel, meta: GridMeta) -> torch.Tensor:
        x, table = x.detach().contiguous().float(), table.detach().contiguous()
        ctx.save_for_backward(x)
        ctx.kernel, ctx.meta, ctx.rows = kernel, meta, len(table)
        return kernel.forward(x, table, meta)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        return None, ctx.kernel.backward(x, grad_out.contiguous().float(), ctx.meta, ctx.rows), None, None


class GridInputGradient(torch.autograd.Function):
    """Jᵀ s for the encoding's Jacobian J in x (N × 3): differentiable in the table and in s, not
    in x. With s = ∂MLP/∂encoding this is the grid's share of ∇f, without storing J."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, s: torch.Tensor, kernel: GridKernel,
                meta: GridMeta) -> torch.Tensor:
        x, table, s = x.detach().contiguous().float(), table.detach().contiguous(), s.detach().contiguous().float()
        ctx.save_for_backward(x, table, s)
        ctx.kernel, ctx.meta = kernel, meta
        return kernel.input_gradient(x, table, meta, s)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        x, table, s = ctx.saved_tensors
        grad_table, grad_s = ctx.kernel.input_gradient_backward(x, table, ctx.meta, s, grad.contiguous().float())
        return None, grad_table, grad_s, None, None
