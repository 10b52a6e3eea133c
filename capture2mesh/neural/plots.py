"""The training curves for the report: loss (log scale) and training-batch PSNR over the steps."""

from __future__ import annotations

import io
import json
from pathlib import Path


def training_curves_png(log_path: Path) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    steps = [row["step"] for row in rows]
    figure, loss_axis = plt.subplots(figsize=(7, 3), dpi=100)
    loss_axis.semilogy(steps, [row["loss"] for row in rows], color="tab:blue", label="loss")
    loss_axis.set_xlabel("step")
    loss_axis.set_ylabel("loss", color="tab:blue")
    psnr_axis = loss_axis.twinx()
    psnr_axis.plot(steps, [row["psnr"] for row in rows], color="tab:orange", label="PSNR (batch)")
    psnr_axis.set_ylabel("PSNR, dB", color="tab:orange")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    return buffer.getvalue()
