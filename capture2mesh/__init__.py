"""capture2mesh: phone video of an object → VR-ready mesh, with Hi-NeuS at its core."""

import os

__version__ = "0.1.0"

# Read by the native libraries when they first start, so set before torch or OpenCV load (batch
# children and Ray workers import this package first too). A user's own value wins.
# MKL's conditional numerical reproducibility: its GEMMs sum in the same order on any thread count,
# so one training gives the same model on 1 or N threads on every CPU (Intel's too).
os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")
# FFmpeg's own log lines ("moov atom not found") would come before our clear message: quiet.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
