"""The compiled C kernels (grid.c, mlp.c, render.c, nearest.c): built at first use with the system's C compiler
into ~/.cache/capture2mesh/native (or $CAPTURE2MESH_CACHE/native), loaded with ctypes. Where no compiler is at
hand, `load()` returns None and every caller takes its PyTorch path (same results, slower).

The wheel ships the C sources, not a built library, so that each machine compiles for its own CPU
(-march=native). The cache folder is the user's own (mode 0700), a library is named by a key over
the sources, the flags, the compiler and the CPU, and its recorded SHA-256 is checked before it is
loaded: a file that does not match is rebuilt, never loaded."""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import torch

from capture2mesh.cache import cache_root

SOURCES = tuple(Path(__file__).with_name(name) for name in ("grid.c", "mlp.c", "render.c", "nearest.c"))
FLAGS = ("-O3", "-fPIC", "-shared", "-fopenmp", "-std=gnu99")
TUNED = ("-march=native",)
"""Tried first, for the CPU's own vector units (docs/decisions.md); a compiler that refuses it builds without."""
_lock = threading.Lock()
_loaded: dict[str, object] = {}


def _cache_dir() -> Path:
    return cache_root() / "native"


def private_cache_dir() -> Path:
    """The kernel folder, made 0700 if it is not: another user must not be able to plant a library there."""
    folder = _cache_dir()
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = folder.stat()
    if info.st_uid != os.getuid():
        raise PermissionError(f"the kernel cache {folder} belongs to another user; "
                              "set CAPTURE2MESH_CACHE to a folder of your own")
    if info.st_mode & 0o077:
        folder.chmod(0o700)
    return folder


def _cpu_identity() -> bytes:
    """What -march=native compiles for: the CPU's model and feature flags (Linux), else its name."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "".join(sorted({line for line in lines if line.startswith(("model name", "flags"))})).encode()
    except OSError:
        return platform.processor().encode()


def _compiler() -> tuple[str, bytes]:
    """The C compiler ($CC, else cc or gcc) and its identity: its resolved path and version line."""
    wanted = os.environ.get("CC")
    compiler = shutil.which(wanted) if wanted else (shutil.which("cc") or shutil.which("gcc"))
    if compiler is None:
        raise OSError(f"no C compiler found ({wanted or 'cc, gcc'})")
    version = subprocess.run([compiler, "--version"], check=False, capture_output=True, text=True, timeout=30).stdout
    return compiler, (os.path.realpath(compiler) + (version.splitlines() or [""])[0]).encode()


def library_key(compiler_identity: bytes) -> str:
    """What the built library depends on: the sources, the flags, the compiler and the CPU."""
    return hashlib.sha256(b"".join(source.read_bytes() for source in SOURCES) + " ".join(FLAGS + TUNED).encode()
                          + platform.machine().encode() + _cpu_identity() + compiler_identity).hexdigest()


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _record_path(library: Path) -> Path:
    return library.with_suffix(".json")


def is_intact(library: Path, key: str) -> bool:
    """Whether `library` was built for `key` and is byte for byte what was built."""
    try:
        record = json.loads(_record_path(library).read_text())
        return record.get("key") == key and record.get("sha256") == _file_digest(library)
    except (OSError, ValueError, AttributeError):
        return False


def _compile(compiler: str, library: Path, key: str) -> None:
    sources = [str(source) for source in SOURCES]
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        built = Path(scratch) / library.name
        try:
            subprocess.run([compiler, *FLAGS, *TUNED, *sources, "-o", str(built), "-lm"], check=True,
                           capture_output=True, text=True, timeout=120)
        except subprocess.CalledProcessError:  # a compiler that does not know -march=native
            subprocess.run([compiler, *FLAGS, *sources, "-o", str(built), "-lm"], check=True,
                           capture_output=True, text=True, timeout=120)
        record = Path(scratch) / "record.json"
        record.write_text(json.dumps({"key": key, "sha256": _file_digest(built)}))
        os.replace(built, library)  # atomic: concurrent builders never load a half-written file
        os.replace(record, _record_path(library))


def load() -> Kernels | None:
    """The compiled kernels, or None (and the reason in `load_error()`) if they cannot be built."""
    with _lock:
        if "kernels" in _loaded or "error" in _loaded:
            return _loaded.get("kernels")  # type: ignore[return-value]
        try:
            compiler, identity = _compiler()
            key = library_key(identity)
            library = private_cache_dir() / f"kernels-{key[:16]}.so"
            if not is_intact(library, key):
                _compile(compiler, library, key)
            _loaded["kernels"] = Kernels(ctypes.CDLL(str(library)))
        except (OSError, subprocess.SubprocessError) as error:
            _loaded["error"] = f"{type(error).__name__}: {getattr(error, 'stderr', '') or error}"
        return _loaded.get("kernels")  # type: ignore[return-value]


def load_error() -> str | None:
    return _loaded.get("error")  # type: ignore[return-value]


def _pointer(tensor: torch.Tensor | None) -> ctypes.c_void_p:
    return ctypes.c_void_p(tensor.data_ptr() if tensor is not None else None)


class Kernels:
    """Thin typed wrappers of the library's functions: every tensor CPU float32 and contiguous."""

    def __init__(self, library: ctypes.CDLL):
        self._library = library
        pointer, size, count = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
        layout = [pointer, size, pointer, count, count, pointer, pointer, pointer,
                  pointer]  # x, n, table, F, L, levels
        mlp = [pointer, size, count, count, count, pointer, pointer, pointer]  # z, n, I, H, O, W1, b1, W2
        signatures = {
            "grid_forward": (layout + [pointer, count], None),
            "grid_backward": (layout + [pointer, count], None),
            "grid_forward_jacobian": (layout + [pointer, pointer, count], None),
            "grid_backward_jacobian": ([pointer, size, pointer, pointer, count, count, pointer, pointer, pointer,
                                        pointer, pointer, count], None),
            "jacobian_apply": ([pointer, pointer, size, size, count, pointer, count], None),
            "jacobian_apply_backward": ([pointer, pointer, size, pointer, size, count, pointer, pointer, count], None),
            "grid_buffer_record": ([pointer, pointer, pointer, size, size, count, pointer], None),
            "relu_mlp_forward": (mlp + [pointer, pointer, pointer, count], count),
            "relu_mlp_backward": (mlp + [pointer] * 7 + [count], count),
            "relu_mlp_takes": ([count, count, count], count),
            "neus_weights_forward": ([pointer] * 4 + [size, count, ctypes.c_float, ctypes.c_float, pointer, pointer,
                                      count], None),
            "neus_weights_backward": ([pointer] * 4 + [size, count, ctypes.c_float, ctypes.c_float] + [pointer] * 5
                                      + [count], None),
            "eikonal_forward": ([pointer, size, pointer, count], None),
            "eikonal_backward": ([pointer, size, ctypes.c_float, pointer, count], None),
            "nearest_index": ([pointer, size, pointer, size, pointer, count], count),
        }
        for name, (arguments, result) in signatures.items():
            getattr(library, name).argtypes = arguments
            getattr(library, name).restype = result

    # The grid encoding (grid.c; native/grid.py gives the meaning)
    @staticmethod
    def _grid_layout(meta) -> tuple:
        return (meta.features, meta.levels, _pointer(meta.resolution), _pointer(meta.offset),
                _pointer(meta.size), _pointer(meta.dense))

    def grid_forward(self, x: torch.Tensor, table: torch.Tensor, meta) -> torch.Tensor:
        """The encoding, N × L·F."""
        out = torch.empty((len(x), meta.levels * meta.features), dtype=torch.float32)
        self._library.grid_forward(_pointer(x), len(x), _pointer(table), *self._grid_layout(meta), _pointer(out),
                                   torch.get_num_threads())
        return out

    def grid_backward(self, x: torch.Tensor, grad_out: torch.Tensor, meta, rows: int) -> torch.Tensor:
        """The table's gradient, given the gradient of the encoding."""
        grad_table = torch.zeros(rows, meta.features, dtype=torch.float32)
        self._library.grid_backward(_pointer(x), len(x), _pointer(grad_out), *self._grid_layout(meta),
                                    _pointer(grad_table), torch.get_num_threads())
        return grad_table

    def grid_forward_jacobian(self, x: torch.Tensor, table: torch.Tensor, meta) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoding (N × L·F) and its Jacobian in x (N × L·F × 3)."""
        out = torch.empty((len(x), meta.levels * meta.features), dtype=torch.float32)
        jacobian = torch.empty((len(x), meta.levels * meta.features, 3), dtype=torch.float32)
        self._library.grid_forward_jacobian(_pointer(x), len(x), _pointer(table), *self._grid_layout(meta),
                                            _pointer(out), _pointer(jacobian), torch.get_num_threads())
        return out, jacobian

    def grid_backward_jacobian(self, x: torch.Tensor, grad_out: torch.Tensor, grad_jacobian: torch.Tensor, meta,
                               rows: int) -> torch.Tensor:
        """The table's gradient, given the gradients of the encoding and of its Jacobian."""
        grad_table = torch.zeros(rows, meta.features, dtype=torch.float32)
        self._library.grid_backward_jacobian(_pointer(x), len(x), _pointer(grad_out), _pointer(grad_jacobian),
                                             *self._grid_layout(meta), _pointer(grad_table), torch.get_num_threads())
        return grad_table

    def jacobian_apply(self, jacobian: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Jᵀ s per point (N × 3) for Jacobians N × W × 3; s (N × W) may be a view of wider rows."""
        out = torch.empty((len(jacobian), 3), dtype=torch.float32)
        self._library.jacobian_apply(_pointer(jacobian), _pointer(s), s.stride(0), len(jacobian), jacobian.shape[1],
                                     _pointer(out), torch.get_num_threads())
        return out

    def jacobian_apply_backward(self, jacobian: torch.Tensor, s: torch.Tensor,
                                grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gradients of Σ grad · Jᵀ s in J (grad ⊗ s) and in s (J grad)."""
        grad_jacobian, grad_s = torch.empty_like(jacobian), torch.empty((len(s), s.shape[1]), dtype=torch.float32)
        self._library.jacobian_apply_backward(_pointer(jacobian), _pointer(s), s.stride(0), _pointer(grad),
                                              len(jacobian),
                                              jacobian.shape[1], _pointer(grad_jacobian), _pointer(grad_s),
                                              torch.get_num_threads())
        return grad_jacobian, grad_s

    def buffer_record(self, points: torch.Tensor, weights: torch.Tensor, sdf: torch.Tensor, samples_per_ray: int,
                      resolution: int, sums: torch.Tensor) -> None:
        """Adds each sample's weight, SDF and one hit to its cell's sums, and each ray one ray hit
        per cell it has samples in (hi_neus.GridBuffer.record): points N × 3 ray by ray, weights
        and sdf N, sums R³ × 4 (Σ w, Σ f, hits, ray hits)."""
        if not sums.is_contiguous() or sums.shape != (resolution ** 3, 4):  # C writes 4 R³ floats there
            raise ValueError(f"buffer_record: sums must be a contiguous {resolution}³ × 4 tensor")
        self._library.grid_buffer_record(_pointer(points), _pointer(weights), _pointer(sdf), len(points),
                                         samples_per_ray, resolution, _pointer(sums))

    # The fused ReLU MLP (mlp.c; relu_mlp.py gives the math)
    def relu_mlp_forward(self, z: torch.Tensor, w1: torch.Tensor, b1: torch.Tensor, w2: torch.Tensor,
                         b2: torch.Tensor, with_slope: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """out = W2 relu(W1 z + b1) + b2 (N × O) and, if asked, ∂out₀/∂z (N × I)."""
        out = torch.empty((len(z), len(w2)), dtype=torch.float32)
        slope = torch.empty_like(z) if with_slope else None
        done = self._library.relu_mlp_forward(_pointer(z), len(z), z.shape[1], len(w1), len(w2), _pointer(w1),
                                              _pointer(b1), _pointer(w2), _pointer(b2), _pointer(out),
                                              _pointer(slope), torch.get_num_threads())
        if not done:
            raise MemoryError("relu_mlp_forward: no memory for the weights' layout")
        return out, slope

    def relu_mlp_backward(self, z: torch.Tensor, w1: torch.Tensor, b1: torch.Tensor, w2: torch.Tensor,
                          grad_out: torch.Tensor, grad_slope: torch.Tensor | None, with_input: bool) -> tuple:
        """(∂/∂z or None, ∂/∂W1, ∂/∂b1, ∂/∂W2, ∂/∂b2) of Σ grad_out · out + Σ grad_slope · slope."""
        grad_z = torch.empty_like(z) if with_input else None
        grads = [torch.empty_like(w1), torch.empty_like(b1), torch.empty_like(w2), torch.empty(len(w2))]
        done = self._library.relu_mlp_backward(
            _pointer(z), len(z), z.shape[1], len(w1), len(w2), _pointer(w1), _pointer(b1), _pointer(w2),
            _pointer(grad_out), _pointer(grad_slope), _pointer(grad_z), *map(_pointer, grads),
            torch.get_num_threads())
        if not done:
            raise MemoryError("relu_mlp_backward: no memory for the per-thread sums")
        return (grad_z, *grads)

    def takes_mlp(self, inputs: int, hidden: int, outputs: int) -> bool:
        """Whether mlp.c takes this shape (as built: hidden a multiple of 8 up to 256; inputs, outputs ≤ 64)."""
        return bool(self._library.relu_mlp_takes(inputs, hidden, outputs))

    # NeuS rendering weights (render.c; rendering.py gives the math)
    MAX_SAMPLES = 4096
    """render.c holds two floats per sample of one ray on the stack (σ's, or α's ratio and T)."""

    def neus_weights_forward(self, sdf: torch.Tensor, gradients: torch.Tensor, directions: torch.Tensor,
                             dists: torch.Tensor, inv_s: float, anneal: float,
                             keep: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """w (rays × samples) from the samples' f and ∇f, the rays' directions and the sections' lengths,
        and if `keep` the sections' sigmoids (rays × samples × 2), for the backward."""
        weights = torch.empty_like(dists)
        sigmoids = torch.empty((*dists.shape, 2), dtype=torch.float32) if keep else None
        self._library.neus_weights_forward(_pointer(sdf), _pointer(gradients), _pointer(directions), _pointer(dists),
                                           dists.shape[0], dists.shape[1], inv_s, anneal, _pointer(weights),
                                           _pointer(sigmoids), torch.get_num_threads())
        return weights, sigmoids

    def neus_weights_backward(self, sdf: torch.Tensor, gradients: torch.Tensor, directions: torch.Tensor,
                              dists: torch.Tensor, inv_s: float, anneal: float, sigmoids: torch.Tensor,
                              grad_weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """∂/∂f (rays × samples), ∂/∂∇f (rays × samples × 3) and ∂/∂s per ray, of Σ grad_weights · w."""
        grad_sdf, grad_gradients = torch.empty_like(dists), torch.empty_like(gradients)
        grad_inv_s = torch.empty(dists.shape[0], dtype=torch.float32)
        self._library.neus_weights_backward(_pointer(sdf), _pointer(gradients), _pointer(directions), _pointer(dists),
                                            dists.shape[0], dists.shape[1], inv_s, anneal, _pointer(sigmoids),
                                            _pointer(grad_weights), _pointer(grad_sdf), _pointer(grad_gradients),
                                            _pointer(grad_inv_s), torch.get_num_threads())
        return grad_sdf, grad_gradients, grad_inv_s

    def eikonal_forward(self, gradients: torch.Tensor) -> torch.Tensor:
        """(|g| − 1)² per gradient (N) of gradients N × 3."""
        squares = torch.empty(len(gradients), dtype=torch.float32)
        self._library.eikonal_forward(_pointer(gradients), len(gradients), _pointer(squares), torch.get_num_threads())
        return squares

    def eikonal_backward(self, gradients: torch.Tensor, upstream: float) -> torch.Tensor:
        """∂/∂g of upstream · Σ (|g| − 1)² (N × 3)."""
        grad = torch.empty_like(gradients)
        self._library.eikonal_backward(_pointer(gradients), len(gradients), upstream, _pointer(grad),
                                       torch.get_num_threads())
        return grad

    # Nearest neighbours for L_geo (nearest.c)
    def nearest_index(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """For each point of a (N × 3), the index (int64) of its nearest point of b (M × 3, M ≥ 1)."""
        index = torch.empty(len(a), dtype=torch.int64)
        if not self._library.nearest_index(_pointer(a), len(a), _pointer(b), len(b), _pointer(index),
                                           torch.get_num_threads()):
            raise MemoryError("nearest_index: no memory for the copy of b")
        return index
