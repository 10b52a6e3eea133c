"""Captures whose poses are already known: nerfstudio/instant-ngp `transforms.json` folders and
NeuS/DTU folders (`cameras_sphere.npz` + `image/` [+ `mask/`]). Poses come out in the capture's
own world frame, OpenCV convention (cam_from_world = [R|t], +z forward, y down).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from capture2mesh.cameras import OPENCV_TO_OPENGL as OPENGL_TO_OPENCV  # its own inverse
from capture2mesh.errors import InputError


@dataclass
class PosedImage:
    path: Path
    K: np.ndarray
    cam_from_world: np.ndarray  # 3×4
    mask: Path | None = None


@dataclass
class PosedCapture:
    kind: str
    images: list[PosedImage]
    distortion: np.ndarray | None = None  # OpenCV k1, k2, p1, p2 (, k3)
    unit_from_world: np.ndarray | None = None  # a given normalization (NeuS scale_mat⁻¹)
    skipped: list[str] = field(default_factory=list)


def source_kind(source: Path) -> str:
    if source.is_dir():
        if (source / "transforms.json").is_file():
            return "transforms"
        if (source / "cameras_sphere.npz").is_file():
            return "neus"
        return "images"
    return "video"


def _find_image(folder: Path, relative: str) -> Path | None:
    path = (folder / relative).resolve()
    if path.is_file():
        return path
    for suffix in (".png", ".jpg", ".jpeg"):  # instant-ngp's NeRF-synthetic lists names without suffix
        if path.with_suffix(path.suffix + suffix).is_file():
            return path.with_suffix(path.suffix + suffix)
    return None


def read_transforms(folder: Path) -> PosedCapture:
    """A nerfstudio or instant-ngp folder; listed images that are missing are skipped."""
    try:
        data = json.loads((folder / "transforms.json").read_text())
        frames = data["frames"]
    except (ValueError, KeyError) as error:
        raise InputError(f"Cannot read {folder / 'transforms.json'}: {error}.",
                         "It must hold a 'frames' list with file_path and transform_matrix.")
    images, skipped = [], []
    for number, frame in enumerate(frames):
        camera_to_world = _frame_matrix(frame, number, folder)
        path = _find_image(folder, frame["file_path"])
        if path is None:
            skipped.append(frame["file_path"])
            continue
        pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if pixels is None:
            raise InputError(f"Cannot read the image {path} (frame {number} of transforms.json).",
                             "Replace the file, or remove its frame from transforms.json.")
        height, width = pixels.shape[:2]
        intr = {**data, **frame}
        w, h = float(intr.get("w", width)), float(intr.get("h", height))
        if "fl_x" in intr:
            fx, fy = float(intr["fl_x"]), float(intr.get("fl_y", intr["fl_x"]))
        elif "camera_angle_x" in intr:
            fx = fy = 0.5 * w / math.tan(0.5 * float(intr["camera_angle_x"]))
        else:
            raise InputError("transforms.json gives no focal length (fl_x or camera_angle_x).",
                             "Add the intrinsics to the file.")
        sx, sy = width / w, height / h  # the JSON may describe another resolution
        K = np.array([[fx * sx, 0, float(intr.get("cx", w / 2)) * sx],
                      [0, fy * sy, float(intr.get("cy", h / 2)) * sy], [0, 0, 1]])
        world_to_camera = np.linalg.inv(camera_to_world @ OPENGL_TO_OPENCV)
        mask = _find_image(folder, frame["mask_path"]) if "mask_path" in frame else None
        images.append(PosedImage(path, K, world_to_camera[:3, :4], mask))
    distortion = np.array([float(data.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")])
    return PosedCapture("transforms", images, distortion if np.any(distortion) else None, None, skipped)


def _frame_matrix(frame: object, number: int, folder: Path) -> np.ndarray:
    """A frame's camera-to-world matrix (OpenGL axes), or an InputError naming the frame."""
    where = f"Frame {number} of {folder / 'transforms.json'}"
    if not isinstance(frame, dict) or "file_path" not in frame or "transform_matrix" not in frame:
        raise InputError(f"{where} has no file_path or no transform_matrix.",
                         "Give every frame both, as nerfstudio and instant-ngp write them.")
    try:
        matrix = np.asarray(frame["transform_matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        matrix = np.zeros(0)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all() or abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise InputError(f"{where}: transform_matrix is not an invertible 4×4 camera-to-world matrix.",
                         "Fix or remove that frame.")
    return matrix


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K and cam_from_world [R|t] from a 3×4 projection matrix P = K [R|t]."""
    K, R, centre = cv2.decomposeProjectionMatrix(P[:3, :4])[:3]
    K = K / K[2, 2]
    centre = centre[:3, 0] / centre[3, 0]
    return K, np.hstack([R, (-R @ centre)[:, None]])


def read_neus(folder: Path) -> PosedCapture:
    """A NeuS/DTU folder; masks (if any) are for evaluation only, never for training."""
    cameras = np.load(folder / "cameras_sphere.npz")
    paths = sorted(p for p in (folder / "image").glob("*") if p.suffix.lower() in (".png", ".jpg"))
    if not paths:
        raise InputError(f"{folder} has cameras_sphere.npz but no images in image/.",
                         "Put the images in image/ (000.png, 001.png, …).")
    masks = {p.stem: p for p in (folder / "mask").glob("*.png")} if (folder / "mask").is_dir() else {}
    images = []
    for index, path in enumerate(paths):
        if f"world_mat_{index}" not in cameras:
            raise InputError(f"cameras_sphere.npz has no world_mat_{index} for {path.name}.",
                             "Give one world_mat per image, in name order.")
        K, cam_from_world = decompose_projection(cameras[f"world_mat_{index}"])
        images.append(PosedImage(path, K, cam_from_world, masks.get(path.stem)))
    scale_mat = cameras.get("scale_mat_0")
    return PosedCapture("neus", images, None, np.linalg.inv(scale_mat) if scale_mat is not None else None)


def read_posed(source: Path) -> PosedCapture:
    capture = read_transforms(source) if source_kind(source) == "transforms" else read_neus(source)
    if not capture.images:
        raise InputError(f"None of the images listed in {source} could be found.",
                         "Check that the image files sit where transforms.json says.")
    return capture
