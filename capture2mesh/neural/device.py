"""The explicit device choice every neural stage makes."""

from __future__ import annotations

import contextlib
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
