"""Reading a capture (a video or a folder of images) and choosing the frames worth keeping.

Selection: the capture is split into as many equal windows as frames wanted; in each window the
sharpest acceptable frame (variance of the Laplacian) is kept. Frames are rejected when they are
blurred relative to the capture's own median sharpness, badly exposed, or nearly identical to the
previously kept frame (the camera stood still).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from capture2mesh.capture import hdr
from capture2mesh.errors import InputError

VIDEO_SUFFIXES = {".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm"}
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".heic", ".heif"}
HEIF_SUFFIXES = {".heic", ".heif"}
"""iPhone photos: OpenCV does not decode HEIF; pi-heif (libheif, decoding only) does, through Pillow."""


@dataclass
class Candidate:
    index: int
    stem: str
    image: np.ndarray  # BGR, already resized
    sharpness: float
    brightness: float  # mean grey of the pixels neither pure black nor blown out (`exposure`)
    clipped: float  # fraction of blown-out pixels (grey ≥ 253)
    thumbnail: np.ndarray
    corrupt: bool = False  # the file is truncated or cannot be decoded: never kept
    turned: bool = False  # turned a quarter clockwise to the orientation of the capture's other photos


def _corrupt(index: int, file_name: str) -> Candidate:
    """The place of a file that does not decode whole; its `stem` holds the file's whole name."""
    return Candidate(index, file_name, np.zeros((1, 1, 3), np.uint8), 0.0, 0.0, 0.0,
                     np.zeros((48, 64), np.float32), corrupt=True)


def _score(stem: str, index: int, image: np.ndarray, max_side: int) -> Candidate:
    scale = max_side / max(image.shape[:2])
    if scale < 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    sharpness = float(cv2.Laplacian(gray, cv2.CV_64F).var())
    clipped = float(np.mean(gray >= 253))
    thumbnail = cv2.resize(gray, (64, 48), interpolation=cv2.INTER_AREA).astype(np.float32)
    return Candidate(index, stem, image, sharpness, exposure(gray), clipped, thumbnail)


def exposure(gray: np.ndarray) -> float:
    """Mean grey level of the pixels that are neither pure black nor blown out: an object lit well
    on a black background is not underexposed. A frame with almost none of them (under 1 %) is
    judged by its plain mean."""
    informative = (gray > 2) & (gray < 253)
    return float(gray[informative].mean()) if informative.mean() >= 0.01 else float(gray.mean())


REASONS = {
    "corrupt": "corrupt or truncated file",
    "blurred": "blurred or featureless",
    "underexposed": "underexposed (too dark)",
    "overexposed": "overexposed (too bright)",
    "duplicate": "duplicate (camera still)",
    "not_chosen": "a sharper frame was near",
}


def video_length(path: Path) -> tuple[int, float]:
    """(frame count, duration in seconds) from the container; (0, 0.0) when unknown."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            return 0, 0.0
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = capture.get(cv2.CAP_PROP_FPS)
        return count, (count / fps if fps > 0 and count > 0 else 0.0)
    finally:
        capture.release()


def iter_video(path: Path, max_side: int, colour: hdr.VideoColour | None = None) -> Iterator[Candidate]:
    """Decoded frames of a video, upright (OpenCV applies the rotation metadata phones write). An
    HDR video (`colour`, from `hdr.probe`) is decoded by FFmpeg and mapped to sRGB (capture/hdr.py)."""
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(
            f"Cannot read {path.name} as a video.",
            "Pass an mp4/mov video (H.264 or HEVC) or a folder of images.",
        )
    capture.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    index = 0
    try:
        ok, frame = capture.read()
        if ok and colour is not None and colour.transfer:  # an HDR transfer: hdr.probe found FFmpeg
            capture.release()
            frames: Iterator[np.ndarray] = hdr.iter_frames(path, colour, frame.shape[:2], max_side)
        else:
            frames = _opencv_frames(capture, frame if ok else None)
        for frame in frames:
            yield _score(f"frame_{index:05d}", index, frame, max_side)
            index += 1
    finally:
        capture.release()
    if index == 0:
        raise InputError(f"{path.name} contains no decodable video frames.",
                         "Check that the file is a complete video (re-export or re-copy it).")


def _opencv_frames(capture: cv2.VideoCapture, first: np.ndarray | None) -> Iterator[np.ndarray]:
    """`first`, then the rest of the frames OpenCV decodes."""
    frame = first
    while frame is not None:
        yield frame
        ok, frame = capture.read()
        frame = frame if ok else None


def list_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def image_folders(folder: Path) -> list[Path]:
    """The folders directly inside `folder` that hold images (a camera's DCIM/100APPLE, …), by name."""
    return [path for path in sorted(folder.iterdir()) if path.is_dir() and list_images(path)]


def other_files(folder: Path) -> str:
    """The files of `folder` that are not images it reads, as "66 × .cr2, 1 × .txt" ('' if none)."""
    counts = Counter(path.suffix.lower() or path.name for path in folder.iterdir()
                     if path.is_file() and path.suffix.lower() not in IMAGE_SUFFIXES and not path.name.startswith("."))
    return ", ".join(f"{n} × {suffix}" for suffix, n in counts.most_common(5))


@cache
def _pillow():
    """Pillow's Image module, able to open HEIF photos."""
    import pi_heif
    from PIL import Image

    pi_heif.register_heif_opener()
    return Image


def read_image(path: Path) -> np.ndarray | None:
    """The photo at `path` as BGR, upright (a JPEG's EXIF orientation, a HEIF's rotation applied),
    or None when it does not decode whole."""
    if path.suffix.lower() not in HEIF_SUFFIXES:
        return cv2.imread(str(path), cv2.IMREAD_COLOR) if decodes_whole(path) else None  # applies EXIF orientation
    try:
        with _pillow().open(path) as image:  # libheif refuses a truncated file
            return cv2.cvtColor(np.asarray(image.convert("RGB")), cv2.COLOR_RGB2BGR)
    except (OSError, ValueError, SyntaxError):
        return None


def decodes_whole(path: Path) -> bool:
    """Whether the image file decodes to its last row: a truncated JPEG or PNG (a copy cut short)
    decodes in OpenCV with its missing part grey, and only a library warning on stderr tells."""
    try:
        with _pillow().open(path) as image:
            image.draft("RGB", (max(1, image.width // 8), max(1, image.height // 8)))  # JPEG: decode at 1/8, fast
            image.load()
        return True
    except (OSError, ValueError, SyntaxError):  # PIL's errors for truncated, corrupt or unknown data
        return False


SIZE_TOLERANCE = 0.05
"""Images whose sides differ by at most this fraction (crops of one video) are centre-cropped to
their common size; larger differences are refused (one shared camera is assumed)."""


TURN = cv2.ROTATE_90_CLOCKWISE
"""How a photo held the other way than the rest is turned (capture/normalize.py: photo_ups knows it)."""


@dataclass(frozen=True)
class FolderLayout:
    """How a folder's photos are made one camera's: the names turned a quarter clockwise (taken in
    the other orientation than most) and the size all are centre-cropped to (None: they share one)."""

    turned: frozenset[str] = frozenset()
    crop_to: tuple[int, int] | None = None  # (width, height)
    focal_lengths: tuple[tuple[float, int], ...] = ()
    """The photos' EXIF focal lengths in mm with their counts, most common first (empty: none recorded)."""


def folder_layout(folder: Path) -> FolderLayout:
    """The folder's `FolderLayout`, from the images' headers, upright (EXIF orientation applied, as
    OpenCV decodes them; a HEIF's rotation is applied on opening). A photo held the other way than
    most (portrait among landscape) is turned a quarter: a quarter turn about the image centre is a
    roll of the camera about its axis, so one camera model still holds for all and the pose takes
    the roll. An InputError when sizes differ by more than SIZE_TOLERANCE."""
    sizes, focal_lengths = {}, Counter()
    for path in list_images(folder):
        try:
            with _pillow().open(path) as image:
                exif = image.getexif()
                turned = exif.get(0x0112, 1) in (5, 6, 7, 8)  # EXIF orientation: a quarter turn
                sizes[path.name] = (image.height, image.width) if turned else (image.width, image.height)
                focal = exif.get_ifd(0x8769).get(0x920A)  # the Exif IFD's FocalLength
        except (OSError, ValueError, SyntaxError):
            continue  # corrupt: left out later, with its reason
        if focal:
            focal_lengths[round(float(focal), 1)] += 1
    lenses = tuple(focal_lengths.most_common())
    portrait = {name for name, (width, height) in sizes.items() if height > width}
    landscape = {name for name, (width, height) in sizes.items() if width > height}
    turn = frozenset(portrait if len(portrait) <= len(landscape) else landscape)  # as many of each: portrait turned
    sizes = {name: (size[::-1] if name in turn else size) for name, size in sizes.items()}
    if len(set(sizes.values())) <= 1:
        return FolderLayout(turn, None, lenses)
    widths, heights = zip(*sizes.values())
    if max(widths) > min(widths) * (1 + SIZE_TOLERANCE) or max(heights) > min(heights) * (1 + SIZE_TOLERANCE):
        first = next(iter(sizes.items()))
        name, size = next((name, size) for name, size in sizes.items() if size != first[1])
        raise InputError(
            f"Images of mixed sizes: {name} is {size[0]}×{size[1]}, {first[0]} is {first[1][0]}×{first[1][1]}"
            f"{' (turned to the orientation of most)' if turn else ''}.",
            "Use images from one camera at one resolution (one shared camera is assumed).",
        )
    return FolderLayout(turn, (min(widths), min(heights)), lenses)


def iter_images(folder: Path, max_side: int, layout: FolderLayout = FolderLayout()) -> Iterator[Candidate]:
    """Images of a folder in name order, EXIF orientation applied, original stems kept, each
    turned and centre-cropped as `layout` says; a corrupt or truncated file comes as a candidate
    marked `corrupt`."""
    for index, path in enumerate(list_images(folder)):
        image = read_image(path)
        if image is None:
            yield _corrupt(index, path.name)
            continue
        if path.name in layout.turned:
            image = cv2.rotate(image, TURN)
        if layout.crop_to is not None:
            width, height = layout.crop_to
            top, left = (image.shape[0] - height) // 2, (image.shape[1] - width) // 2
            image = image[top:top + height, left:left + width]
        candidate = _score(path.stem, index, image, max_side)
        candidate.turned = path.name in layout.turned
        yield candidate


@dataclass
class Selection:
    kept: list[Candidate]
    rejected: dict[str, int]
    source_frames: int
    sharpness: list[float]
    corrupt_files: list[str]


def select_frames(candidates: Iterable[Candidate], total: int, target: int, blur_ratio: float,
                  duplicate_threshold: float, dark: float, bright: float,
                  max_clipped: float, on_frame: Callable[[], None] | None = None) -> Selection:
    """Pick at most `target` frames spread over a capture of about `total` frames.

    Streams: only the best frame of each window is held in memory. A window's best frame that is
    blurred relative to the whole capture's median sharpness means the whole window is blurred.
    """
    rejected = dict.fromkeys(REASONS, 0)
    windows = max(1, min(target, total))
    best: dict[int, Candidate] = {}
    sharpness: list[float] = []
    corrupt_files: list[str] = []
    count = 0
    for c in candidates:
        count += 1
        if on_frame:
            on_frame()
        if c.corrupt:
            rejected["corrupt"] += 1
            corrupt_files.append(c.stem)
            continue
        sharpness.append(c.sharpness)
        if c.brightness < dark:
            rejected["underexposed"] += 1
            continue
        if c.brightness > bright or c.clipped > max_clipped:
            rejected["overexposed"] += 1
            continue
        window = min(windows - 1, c.index * windows // max(total, 1))
        if window in best:
            rejected["not_chosen"] += 1
            if c.sharpness <= best[window].sharpness:
                continue
        best[window] = c
    median_sharpness = float(np.median(sharpness)) if sharpness else 0.0
    kept: list[Candidate] = []
    for window in sorted(best):
        c = best[window]
        if c.sharpness < blur_ratio * median_sharpness or c.sharpness < 1e-3:
            rejected["blurred"] += 1
        elif kept and float(np.abs(c.thumbnail - kept[-1].thumbnail).mean()) < duplicate_threshold:
            rejected["duplicate"] += 1
        else:
            kept.append(c)
    return Selection(kept, rejected, count, sharpness, corrupt_files)


def contact_sheet(images: list[np.ndarray], columns: int = 10, cell_width: int = 160) -> np.ndarray:
    """One image with a thumbnail of every kept frame, in order."""
    cells = []
    for image in images:
        scale = cell_width / image.shape[1]
        cells.append(cv2.resize(image, (cell_width, max(1, int(round(image.shape[0] * scale))))))
    cell_height = max(c.shape[0] for c in cells)
    rows = []
    for start in range(0, len(cells), columns):
        row = [np.pad(c, ((0, cell_height - c.shape[0]), (0, 0), (0, 0))) for c in cells[start:start + columns]]
        row += [np.zeros((cell_height, cell_width, 3), np.uint8)] * (columns - len(row))
        rows.append(np.hstack(row))
    return np.vstack(rows)
