"""The explicit device choice every neural stage makes."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
from pathlib import Path
from typing import Iterator

import torch


def resolve_device(name: str) -> torch.device:
    """'auto' → CUDA when available, else the CPU; 'cuda' and 'cpu' as asked."""
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


@contextlib.contextmanager
def flush_denormals(device: torch.device) -> Iterator[None]:
    """On the CPU, treat denormal floats as zero while the block runs (then restore the default).
    Tiny grid features and gradients are otherwise denormal, which made a training step 1.4× slower."""
    enabled = device.type == "cpu" and torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if enabled:
            torch.set_flush_denormal(False)


_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3  # glibc's mallopt parameters (malloc.h)
_GLIBC_DEFAULTS = {_M_TRIM_THRESHOLD: 128 * 1024, _M_TOP_PAD: 0}
"""Restored after the block. The mmap threshold stays at 32 MiB: glibc has no way back to its own
rule, which raises the threshold to each freed mmapped block's size (up to 32 MiB) anyway."""


def _glibc():
    """The C library, if it is glibc (it has mallopt and malloc_trim); else None."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None
    except OSError:
        return None


@contextlib.contextmanager
def retain_freed_memory(device: torch.device) -> Iterator[bool]:
    """On the CPU with glibc, keep freed memory in the process while the block runs, then give it
    back (malloc_trim). A training step allocates and frees tensors of megabytes; glibc serves the
    larger ones with fresh mmaps and trims the heap top, so each step faults in tens of megabytes
    anew, which a virtual machine makes slow. Kept, they are reused (docs/decisions.md).
    Yields whether it applied (not on other C libraries, nor on CUDA)."""
    libc = _glibc() if device.type == "cpu" else None
    applied = libc is not None and all(libc.mallopt(option, value) == 1 for option, value in (
        (_M_MMAP_THRESHOLD, 32 * 1024 * 1024),  # glibc's ceiling: larger blocks are always mmapped
        (_M_TRIM_THRESHOLD, 2 ** 31 - 1), (_M_TOP_PAD, 64 * 1024 * 1024)))
    try:
        yield applied
    finally:
        if libc is not None:
            for option, value in _GLIBC_DEFAULTS.items():
                libc.mallopt(option, value)
            libc.malloc_trim(0)


def native_bfloat16(device: torch.device) -> bool:
    """Whether bfloat16 matmuls run natively here, not emulated: GPUs that support it, CPUs with
    AMX or AVX-512 BF16 (read from /proc/cpuinfo; False where it cannot be read)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    try:
        flags = set(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        return False
    return bool(flags & {"amx_bf16", "avx512_bf16"})
