"""The explicit device choice every neural stage makes."""

from __future__ import annotations

import torch


def resolve_device(name: str) -> torch.device:
    """'auto' → CUDA when available, else the CPU; 'cuda' and 'cpu' as asked."""
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")
