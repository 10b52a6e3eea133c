"""Camera conventions shared by every module that reads or writes poses."""

from __future__ import annotations

import numpy as np

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Flips y and z: turns an OpenCV camera-to-world (x right, y down, z forward) into nerfstudio's
OpenGL one (x right, y up, z back) when multiplied on the right. It is its own inverse, so the
same matrix converts back."""
