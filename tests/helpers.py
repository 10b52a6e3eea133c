"""Helpers shared by tests: make videos and image folders from arrays, and simple meshes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh

from capture2mesh.synthetic.render import write_video


def example_images(example: Path) -> list[np.ndarray]:
    return [cv2.imread(str(p)) for p in sorted((example / "images").glob("*.png"))]


def video_from(path: Path, images_bgr: list[np.ndarray], fps: int = 10) -> Path:
    write_video(path, [image[:, :, ::-1] for image in images_bgr], fps)
    return path


def folder_from(folder: Path, images_bgr: list[np.ndarray], suffix: str = ".png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images_bgr):
        cv2.imwrite(str(folder / f"img_{i:03d}{suffix}"), image)
    return folder


def glb_vertex_colours(path):
    """The one mesh of a GLB and its COLOR_0 (trimesh keeps COLOR_0 as a vertex attribute when
    the primitive has a material, as our vertex-coloured GLBs do)."""
    import trimesh

    mesh = next(iter(trimesh.load(path).geometry.values()))
    if mesh.visual.kind == "vertex":
        return mesh, np.asarray(mesh.visual.vertex_colors)
    return mesh, np.asarray(mesh.visual.vertex_attributes["color"])


def marker_example(folder: Path, frames: int, side: float, pattern: str, marker_id: int) -> Path:
    """The example capture with a printed marker on its ground (scene units: metres), rendered fast."""
    from capture2mesh.synthetic.render import ExampleSpec, render_example

    render_example(folder, ExampleSpec(frames=frames, supersample=1, marker_size=side, marker_pattern=pattern,
                                       marker_id=marker_id))
    return folder


def one_sided_floor(height: float, size: float) -> trimesh.Trimesh:
    """A square floor at `height`, `size` wide, facing up only, as a reconstruction's floor."""
    floor = trimesh.creation.box(extents=(size, size, 0.01)).subdivide()
    floor.apply_translation([0, 0, height - 0.005])
    floor.update_faces(floor.face_normals[:, 2] > 0.9)  # one-sided, as a reconstruction's floor
    return floor


BT709_TO_BT2020 = np.array([[0.6274, 0.3293, 0.0433], [0.0691, 0.9195, 0.0114], [0.0164, 0.0880, 0.8956]])
"""Linear RGB, BT.709 primaries to BT.2020's (ITU-R BT.2087)."""


def hdr_signal(images_bgr: np.ndarray, transfer: str) -> np.ndarray:
    """sRGB frames (… × 3, BGR uint8) as a phone's HDR signal, R'G'B' in [0, 1] with BT.2020 primaries,
    by BT.2408's SDR-to-HDR mapping: SDR white at HLG's 75 % or PQ's 203 cd/m². Written from the
    standards' forward formulas (OETF, inverse EOTF), independently of capture/hdr.py's inverses."""
    srgb = images_bgr[..., ::-1] / 255.0
    light = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4) @ BT709_TO_BT2020.T
    if transfer == "HLG":  # BT.2100 OETF; 75 % signal is scene light 0.26496
        a, b, c = 0.17883277, 0.28466892, 0.55991073
        scene = light * 0.26496256
        return np.where(scene <= 1 / 12, np.sqrt(3 * scene), a * np.log(np.maximum(12 * scene - b, 1e-12)) + c)
    m1, m2, c1, c2, c3 = 2610 / 16384, 2523 / 32, 3424 / 4096, 2413 / 128, 2392 / 128  # ST 2084, inverse EOTF
    y = (light * 203 / 10000) ** m1
    return ((c1 + c2 * y) / (1 + c3 * y)) ** m2


def hdr_video_from(path: Path, images_bgr: list[np.ndarray], transfer: str, fps: int = 10) -> Path:
    """An HEVC video at 10 bits as a phone films HDR: BT.2020 Y'CbCr, limited range, tagged HLG or PQ."""
    import subprocess

    import imageio_ffmpeg

    height, width = images_bgr[0].shape[:2]
    trc = {"HLG": "arib-std-b67", "PQ": "smpte2084"}[transfer]
    command = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-v", "error", "-f", "rawvideo", "-pix_fmt", "yuv444p10le",
               "-s", f"{width}x{height}", "-r", str(fps), "-i", "-", "-pix_fmt", "yuv420p10le", "-c:v", "libx265",
               "-x265-params", f"log-level=error:crf=14:colorprim=bt2020:transfer={trc}:colormatrix=bt2020nc",
               "-color_primaries", "bt2020", "-color_trc", trc, "-colorspace", "bt2020nc", "-tag:v", "hvc1",
               str(path)]
    kr, kb = 0.2627, 0.0593  # BT.2020's luma weights
    planes = []
    for image in images_bgr:
        signal = hdr_signal(image, transfer)
        luma = kr * signal[..., 0] + (1 - kr - kb) * signal[..., 1] + kb * signal[..., 2]
        cb, cr = (signal[..., 2] - luma) / (2 * (1 - kb)), (signal[..., 0] - luma) / (2 * (1 - kr))
        planes.append(np.stack([64 + 876 * luma, 512 + 896 * cb, 512 + 896 * cr]).round().clip(0, 1023))
    subprocess.run(command, input=np.stack(planes).astype("<u2").tobytes(), check=True)
    return path


def example_photos_some_upright(folder: Path, spec, upright: set[int]) -> np.ndarray:
    """Photos of the example's scene into `folder`, those in `upright` taken with the phone held
    upright: the camera rolled a quarter, the photo stored as a phone shows it (upright, height and
    width swapped). Returns the cameras (camera-to-world, OpenCV axes; the world's up is +z)."""
    from capture2mesh.synthetic.render import Renderer, intrinsics, orbit_cameras, to_srgb8
    from capture2mesh.synthetic.scene import build_scene, procedural_object_mesh

    rng = np.random.default_rng(spec.seed)  # drawn in render_example's order: the same scene and orbit
    mesh = procedural_object_mesh()
    renderer = Renderer(build_scene(rng, mesh, None))
    cameras = orbit_cameras(spec, 0.55 * float(mesh.bounds[1][2]), rng)
    focal = intrinsics(spec)[0, 0]
    folder.mkdir(parents=True, exist_ok=True)
    for i, camera in enumerate(cameras):
        width, height = (spec.height, spec.width) if i in upright else (spec.width, spec.height)
        K = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1.0]])
        colour, _ = renderer.render(camera, K, width, height, spec.supersample)
        cv2.imwrite(str(folder / f"photo_{i:03d}.png"), to_srgb8(colour)[:, :, ::-1])
    return cameras
