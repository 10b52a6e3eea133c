"""Pictures of a capture for people: cameras, sparse points and the unit sphere."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_cameras(path: Path, centres: np.ndarray, points: np.ndarray, colours: np.ndarray) -> None:
    """Top and side views of camera centres, sparse points and the unit sphere (z up)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(10, 5))
    circle = np.linspace(0, 2 * np.pi, 200)
    near = np.linalg.norm(points, axis=1) < 3 * max(1.0, float(np.median(np.linalg.norm(centres, axis=1))))
    for ax, (a, b), title in zip(axes, ((0, 1), (0, 2)), ("top (x–y)", "side (x–z)")):
        ax.scatter(points[near, a], points[near, b], s=1, c=colours[near] / 255.0)
        ax.plot(centres[:, a], centres[:, b], "-o", ms=2, color="tab:red", label="cameras")
        ax.plot(np.cos(circle), np.sin(circle), color="black", lw=1, label="unit sphere")
        ax.set_aspect("equal")
        ax.set_title(title)
    axes[0].legend(loc="upper right")
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
