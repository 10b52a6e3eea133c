"""Camera conventions shared by every module that reads or writes poses."""

from __future__ import annotations

import numpy as np

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Flips y and z: turns an OpenCV camera-to-world (x right, y down, z forward) into nerfstudio's
OpenGL one (x right, y up, z back) when multiplied on the right. It is its own inverse, so the
same matrix converts back."""


def projections(transforms: dict) -> list[np.ndarray]:
    """K [R | t] per frame of a transforms.json (camera-to-world, OpenGL axes; intrinsics per frame or
    shared at the top level): world points to pixels, OpenCV's convention (depth = the third row)."""
    out = []
    for frame in transforms["frames"]:
        value = {key: frame.get(key, transforms.get(key)) for key in ("fl_x", "fl_y", "cx", "cy")}
        K = np.array([[value["fl_x"], 0, value["cx"]], [0, value["fl_y"], value["cy"]], [0, 0, 1.0]])
        camera_to_world = np.asarray(frame["transform_matrix"]) @ OPENCV_TO_OPENGL
        out.append(K @ np.linalg.inv(camera_to_world)[:3])
    return out
