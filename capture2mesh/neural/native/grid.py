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
_lock = threading.Lock()
_loaded: dict[str, object] = {}


def _cache_dir() -> Path:
    root = os.environ.get("CAPTURE2MESH_CACHE") or Path.home() / ".cache" / "capture2mesh"
    return Path(root) / "native"


def _compile(library: Path) -> None:
    wanted = os.environ.get("CC")
    compiler = shutil.which(wanted) if wanted else (shutil.which("cc") or shutil.which("gcc"))
    if compiler is None:
        raise OSError(f"no C compiler found ({wanted or 'cc, gcc'})")
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        built = Path(scratch) / library.name
        subprocess.run([compiler, *FLAGS, str(SOURCE), "-o", str(built), "-lm"], check=True,
                       capture_output=True, text=True, timeout=120)
        os.replace(built, library)  # atomic: concurrent builders never load a half-written file


def load() -> "GridKernel | None":
    """The compiled kernel, or None (and the reason in `load_error()`) if it cannot be built."""
    with _lock:
        if "kernel" in _loaded or "error" in _loaded:
            return _loaded.get("kernel")  # type: ignore[return-value]
        digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(FLAGS).encode() + platform.machine().encode())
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
        arguments = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                     ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        for name in ("grid_forward", "grid_jacobian"):
            getattr(library, name).argtypes = arguments
        for name in ("grid_backward", "grid_jacobian_backward"):
            getattr(library, name).argtypes = arguments + [ctypes.c_int64]
        for name in ("grid_forward", "grid_jacobian", "grid_backward", "grid_jacobian_backward"):
            getattr(library, name).restype = None

    @staticmethod
    def _layout(meta: "GridMeta") -> tuple:
        return (meta.features, meta.levels, _pointer(meta.resolution), _pointer(meta.offset),
                _pointer(meta.size), _pointer(meta.dense))

    def forward(self, x: torch.Tensor, table: torch.Tensor, meta: "GridMeta", jacobian: bool = False) -> torch.Tensor:
        """The encoding (N × L·F) or, with `jacobian`, its derivative in x (N × L·F × 3)."""
        shape = (len(x), meta.levels * meta.features) + ((3,) if jacobian else ())
        out = torch.empty(shape, dtype=torch.float32)
        kernel = self._library.grid_jacobian if jacobian else self._library.grid_forward
        kernel(_pointer(x), len(x), _pointer(table), *self._layout(meta), _pointer(out), torch.get_num_threads())
        return out

    def backward(self, x: torch.Tensor, grad_out: torch.Tensor, meta: "GridMeta", rows: int,
                 jacobian: bool = False) -> torch.Tensor:
        """The table's gradient, given the gradient of the encoding (or of its Jacobian)."""
        threads = max(1, min(torch.get_num_threads(), len(x) // 4096 + 1))
        per_thread = torch.zeros(threads, rows, meta.features, dtype=torch.float32)
        kernel = self._library.grid_jacobian_backward if jacobian else self._library.grid_backward
        kernel(_pointer(x), len(x), _pointer(grad_out), *self._layout(meta), _pointer(per_thread), threads, rows)
        return per_thread.sum(0) if threads > 1 else per_thread[0]


class GridMeta:
    """The per-level layout, as contiguous CPU tensors the kernel reads."""

    def __init__(self, resolutions: list[int], offsets: list[int], sizes: list[int], dense: list[bool], features: int):
        self.resolution = torch.tensor(resolutions, dtype=torch.int32)
        self.offset = torch.tensor(offsets, dtype=torch.int64)
        self.size = torch.tensor(sizes, dtype=torch.int64)
        self.dense = torch.tensor(dense, dtype=torch.uint8)
        self.levels, self.features = len(resolutions), features


class GridFunction(torch.autograd.Function):
    """encoding(x; table), or with `jacobian` its derivative in x: both linear in the table and
    differentiable in it only (x must not require grad)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor, kernel: GridKernel, meta: GridMeta,
                jacobian: bool = False) -> torch.Tensor:
        x, table = x.detach().contiguous().float(), table.detach().contiguous()
        ctx.save_for_backward(x)
        ctx.kernel, ctx.meta, ctx.rows, ctx.jacobian = kernel, meta, len(table), jacobian
        return kernel.forward(x, table, meta, jacobian)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        grad_table = ctx.kernel.backward(x, grad_out.contiguous().float(), ctx.meta, ctx.rows, ctx.jacobian)
        return None, grad_table, None, None, None
