"""HDR videos (HLG or PQ, as phones film them by default) turned into the sRGB frames the pipeline reads.

An iPhone films HEVC at 10 bits with the HLG transfer and BT.2020 primaries; OpenCV's decoder hands
such frames on as if they were SDR, dark and dull, and the mesh's colours come out so. Here FFmpeg
(imageio-ffmpeg's build) describes the stream; an HDR stream's frames come from it as 16-bit
R'G'B' and are mapped to SDR as ITU-R BT.2408 maps HDR to SDR: the transfer inverted to light, the
HDR reference white (HLG: 75 % signal; PQ: 203 cd/m²) placed at SDR white, BT.2020 primaries
converted to BT.709's, highlights above white rolled off, then sRGB encoded.
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

HDR_TRANSFERS = {"arib-std-b67": "HLG", "smpte2084": "PQ"}
"""FFmpeg's names of the HDR transfers, and ours."""

HLG_REFERENCE_WHITE = 0.75
"""HLG signal of diffuse white (BT.2408): mapped to SDR white."""
PQ_REFERENCE_WHITE = 203.0
"""PQ luminance of diffuse white in cd/m² (BT.2408): mapped to SDR white."""
KNEE = 0.8
"""Linear SDR level above which highlights are compressed smoothly towards white instead of clipped."""

BT2020_TO_BT709 = np.array([[1.6605, -0.5876, -0.0728],
                            [-0.1246, 1.1329, -0.0083],
                            [-0.0182, -0.1006, 1.1187]], np.float32)
"""Linear RGB with BT.2020 primaries to BT.709's (BT.2087); colours outside BT.709 come out negative and clip."""


@dataclass(frozen=True)
class VideoColour:
    transfer: str | None  # "HLG", "PQ" or None (SDR: OpenCV decodes it)
    wide: bool  # BT.2020 primaries
    description: str  # FFmpeg's: pixel format and (range, matrix/primaries/transfer)


@cache
def ffmpeg() -> str | None:
    """imageio-ffmpeg's FFmpeg executable, None where it has none for this platform."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return None


def probe(path: Path) -> VideoColour:
    """The colour of the video's first video stream, from FFmpeg's description of it (SDR where
    FFmpeg is missing or says nothing)."""
    executable = ffmpeg()
    if executable is None:
        return VideoColour(None, False, "")
    text = subprocess.run([executable, "-hide_banner", "-i", str(path)], capture_output=True, text=True,
                          errors="replace").stderr
    line = next((line for line in text.splitlines() if re.search(r"Stream #\S+.*: Video:", line)), "")
    match = re.search(r"Video: [^,]+(?:\([^)]*\))*, (\w+(?:\([^)]*\))?)", line)
    transfer = next((ours for name, ours in HDR_TRANSFERS.items() if name in line), None)
    return VideoColour(transfer, "bt2020" in line, match.group(1) if match else "")


def iter_frames(path: Path, colour: VideoColour, upright: tuple[int, int], max_side: int) -> Iterator[np.ndarray]:
    """The video's frames as BGR uint8 in sRGB, upright (FFmpeg applies the rotation flag, as
    OpenCV does). `upright`: the frames' (height, width) after rotation, as OpenCV gives them;
    FFmpeg shrinks them by the largest whole factor that divides both sides and keeps the longer at
    least `max_side` (the frame selection resizes them the rest of the way)."""
    height, width = upright
    factor = max(1, max(height, width) // max_side)
    while factor > 1 and (height % factor or width % factor):
        factor -= 1  # an exact factor: the aspect ratio, and so the intrinsics, stay as filmed
    height, width = height // factor, width // factor
    command = [ffmpeg(), "-v", "error", "-nostdin", "-i", str(path), "-map", "0:v:0",
               "-vf", f"scale={width}:{height}:flags=area", "-f", "rawvideo", "-pix_fmt", "rgb48le", "-"]
    size = height * width * 3 * 2
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL) as process:
        assert process.stdout is not None
        try:
            while len(data := process.stdout.read(size)) == size:
                yield to_srgb(np.frombuffer(data, np.uint16).reshape(height, width, 3), colour)
        finally:
            process.kill()


def to_srgb(rgb: np.ndarray, colour: VideoColour) -> np.ndarray:
    """16-bit HDR R'G'B' (H × W × 3, RGB order) → 8-bit sRGB, BGR order (see the module's docstring)."""
    light = _to_light_table(colour.transfer)[rgb]  # SDR-relative linear light: reference white = 1
    if colour.wide:
        light = cv2.transform(light, BT2020_TO_BT709)
    light = np.clip(light, 0.0, None)
    peak = np.maximum(np.maximum(light[..., 0], light[..., 1]), light[..., 2])[..., None]  # max(axis=2) is slow
    compressed = KNEE + (1 - KNEE) * (1 - np.exp(-(peak - KNEE) / (1 - KNEE)))  # slope 1 at the knee, → 1
    light *= np.where(peak > KNEE, compressed / np.maximum(peak, 1e-6), 1.0)  # hue kept: all channels alike
    encoded = _SRGB_ENCODE[np.clip(light * 65535 + 0.5, 0, 65535).astype(np.int32)]
    return np.ascontiguousarray(encoded[..., ::-1])


@cache
def _to_light_table(transfer: str) -> np.ndarray:
    """Each 16-bit code value's linear light, SDR white at 1 (65536 float32 entries)."""
    signal = np.arange(65536, dtype=np.float64) / 65535
    if transfer == "HLG":  # BT.2100's inverse OETF: scene light in [0, 1]
        light = hlg_to_scene_light(signal) / hlg_to_scene_light(np.array(HLG_REFERENCE_WHITE))
    else:  # PQ's EOTF: display light in cd/m²
        light = pq_to_luminance(signal) / PQ_REFERENCE_WHITE
    return light.astype(np.float32)


HLG_A, HLG_B, HLG_C = 0.17883277, 0.28466892, 0.55991073


def hlg_to_scene_light(signal: np.ndarray) -> np.ndarray:
    """BT.2100 HLG inverse OETF: signal E' in [0, 1] → normalised scene light E in [0, 1]."""
    upper = (np.exp((np.maximum(signal, 0.5) - HLG_C) / HLG_A) + HLG_B) / 12
    return np.where(signal <= 0.5, signal * signal / 3, upper)


PQ_M1, PQ_M2, PQ_C1, PQ_C2, PQ_C3 = 2610 / 16384, 2523 / 4096 * 128, 3424 / 4096, 2413 / 4096 * 32, 2392 / 4096 * 32


def pq_to_luminance(signal: np.ndarray) -> np.ndarray:
    """SMPTE ST 2084 (PQ) EOTF: signal in [0, 1] → luminance in cd/m² (0–10,000)."""
    power = np.power(signal, 1 / PQ_M2)
    return 10000 * np.power(np.maximum(power - PQ_C1, 0) / (PQ_C2 - PQ_C3 * power), 1 / PQ_M1)


def _srgb_encode_table() -> np.ndarray:
    linear = np.arange(65536) / 65535
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)
    return np.round(encoded * 255).astype(np.uint8)


_SRGB_ENCODE = _srgb_encode_table()
