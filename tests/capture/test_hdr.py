from __future__ import annotations

import numpy as np
import pytest

from capture2mesh.capture import hdr
from tests.helpers import hdr_signal, hdr_video_from, video_from


def _mapped(images_bgr: np.ndarray, transfer: str) -> np.ndarray:
    """The HDR signal of sRGB images as a decoder gives it (16 bits), mapped back to sRGB."""
    code = np.round(hdr_signal(images_bgr, transfer) * 65535).astype(np.uint16)
    return hdr.to_srgb(code, hdr.VideoColour(transfer, True, ""))


@pytest.mark.parametrize("transfer", ["HLG", "PQ"])
def test_sdr_colours_come_back_from_an_hdr_signal(transfer):
    rng = np.random.default_rng(0)
    colours = rng.integers(0, 256, (1, 4000, 3)).astype(np.uint8)
    colours = colours[:, colours.max(-1)[0] <= 225]  # under the highlight knee (linear 0.8 ≈ sRGB 231)
    back = _mapped(colours, transfer)
    assert np.abs(back.astype(int) - colours).max() <= 2


@pytest.mark.parametrize("transfer", ["HLG", "PQ"])
def test_highlights_above_sdr_white_roll_off_below_white_in_order_and_keep_their_hue(transfer):
    signal = np.linspace(0.3, 1.0, 50) if transfer == "HLG" else np.linspace(0.5, 0.75, 50)  # up to 1,000 cd/m²
    grey = np.repeat(np.round(signal * 65535).astype(np.uint16)[None, :, None], 3, axis=2)
    levels = hdr.to_srgb(grey, hdr.VideoColour(transfer, True, ""))[0, :, 0].astype(int)
    assert np.all(np.diff(levels) >= 0) and levels[-1] <= 255 and levels[-1] >= 250
    assert len(set(levels[levels > 235])) >= 5  # rolled off through several levels, not clipped at once
    orange = np.array([[[40, 140, 255]]], np.uint8)  # BGR, at SDR white: the knee compresses all channels alike
    brighter = hdr.to_srgb(np.round(np.clip(hdr_signal(orange, transfer) * 1.06, 0, 1) * 65535).astype(np.uint16),
                           hdr.VideoColour(transfer, True, ""))[0, 0].astype(int)
    assert brighter[2] > brighter[1] > brighter[0]


def test_an_hlg_video_is_told_from_an_sdr_one(tiny_example, tmp_path):
    from tests.helpers import example_images

    images = example_images(tiny_example)[:4]
    colour = hdr.probe(hdr_video_from(tmp_path / "hlg.mov", images, "HLG"))
    assert colour.transfer == "HLG" and colour.wide and "arib-std-b67" in colour.description
    assert hdr.probe(hdr_video_from(tmp_path / "pq.mov", images, "PQ")).transfer == "PQ"
    sdr = hdr.probe(video_from(tmp_path / "sdr.mp4", images))
    assert sdr.transfer is None and not sdr.wide
