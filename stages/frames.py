"""frames: sample the sharpest, well-exposed, distinct frames from a video or an image folder."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from capture2mesh.capture import frames as capture
from capture2mesh.capture import hdr, importers
from capture2mesh.engine import SOURCE, Stage, StageContext, runtime, setting
from capture2mesh.engine.report import Section, image_file
from capture2mesh.errors import InputError


@dataclass(frozen=True)
class FramesParams:
    target_frames: int = setting(60, "How many frames of a video to keep, spread over the whole capture (an image "
                                     "folder keeps every usable photo).",
                                 minimum=2, maximum=10000)
    max_side: int = setting(640, "Longest image side after resizing, in pixels.", minimum=64, maximum=8192)
    min_frames: int = setting(20, "Fewer usable frames than this is an error (too few views to reconstruct).",
                              minimum=2, maximum=10000)
    min_duration_s: float = setting(3.0, "A video shorter than this is too short to orbit an object.",
                                    minimum=0, maximum=3600)
    blur_ratio: float = setting(0.35, "Reject a frame whose sharpness is below this fraction of the capture's median.",
                                minimum=0, maximum=1)
    duplicate_threshold: float = setting(1.0, "Mean grey-level difference (0–255) below which a frame repeats the "
                                              "previous one.",
                                         minimum=0, maximum=255)
    dark: float = setting(20.0, "Mean grey level (0–255, of the pixels neither pure black nor white) below which a "
                                "frame is underexposed.", minimum=0, maximum=254)
    bright: float = setting(235.0, "Mean grey level (0–255, of the pixels neither pure black nor white) above which "
                                   "a frame is overexposed.", minimum=1, maximum=255)
    max_clipped: float = setting(0.5, "Largest fraction of blown-out (white) pixels in a usable frame.",
                                 minimum=0, maximum=1)
    threads: int = runtime(0, "OpenCV threads (0: the run's --threads, else all cores).", minimum=0, maximum=1024)

    def __post_init__(self) -> None:
        if self.target_frames < self.min_frames:
            raise InputError(f"frames.target_frames ({self.target_frames}) is below frames.min_frames "
                             f"({self.min_frames}): no capture could pass.",
                             "Raise frames.target_frames or lower frames.min_frames.")
        if self.dark >= self.bright:
            raise InputError(f"frames.dark ({self.dark:g}) is not below frames.bright ({self.bright:g}): every "
                             "frame would be under- or overexposed.", "Keep frames.dark below frames.bright.")


class FramesStage(Stage):
    name = "frames"
    version = "5"  # 3: corrupt images rejected; exposure of the informative pixels; a folder keeps every photo;
    # 4: HEIC; 5: HDR video mapped to sRGB, photos held the other way turned to the rest
    summary = "Sample sharp, distinct frames from the video or image folder."
    Params = FramesParams
    inputs = (SOURCE,)
    outputs = ("images/", "masks/", "frames.json", "contact_sheet.jpg")
    key_figures = ("source_frames", "kept")

    def run(self, ctx: StageContext, params: FramesParams) -> dict[str, Any]:
        source = ctx.source
        assert source is not None
        if params.threads:
            cv2.setNumThreads(params.threads)
        ctx.output_dir("masks")  # filled only by captures that ship masks
        kind = importers.source_kind(source)
        colour, lenses = None, ()
        if kind in ("transforms", "neus"):
            return self._import_posed(ctx, params, importers.read_posed(source))
        if source.is_dir():
            paths = capture.list_images(source)
            if not paths and (folders := capture.image_folders(source)):
                names = ", ".join(folder.name for folder in folders[:5]) + (" …" if len(folders) > 5 else "")
                raise InputError(f"The folder {source} holds no images itself; its photos are in {len(folders)} "
                                 f"folder{'' if len(folders) == 1 else 's'} inside it: {names}.",
                                 f"Run on one capture's folder (capture2mesh run {folders[0]}), or reconstruct "
                                 f"each folder as its own capture with `capture2mesh batch {source}`.")
            if not paths:
                others = capture.other_files(source)
                found = f" it can read (it holds {others})" if others else ""
                raise InputError(f"The folder {source} holds no images{found}.",
                                 f"Put JPEG, PNG or HEIC photos in it ({', '.join(sorted(capture.IMAGE_SUFFIXES))}); "
                                 "export camera RAW files as JPEG first.")
            if len(paths) < params.min_frames:
                raise InputError(
                    f"The folder {source.name} holds {len(paths)} image{'' if len(paths) == 1 else 's'}; at least "
                    f"{params.min_frames} are needed to reconstruct an object.",
                    "Add photos all round the object (every 10–20°, and a higher ring), or film a video orbit.")
            layout = capture.folder_layout(source)
            if layout.turned:
                ctx.log.info("%d photos held the other way than the rest are turned a quarter to match: %s",
                             len(layout.turned), ", ".join(sorted(layout.turned)[:10]))
            lenses = layout.focal_lengths
            if len(lenses) > 1:
                counts = ", ".join(f"{count} at {focal:g} mm" for focal, count in lenses)
                ctx.warn(f"the photos were taken at {len(lenses)} focal lengths ({counts}): one camera "
                         "is assumed, so those at the rarer ones may not be posed; take every photo at one zoom")
            crop_to = layout.crop_to
            if crop_to is not None:
                ctx.warn(f"the images differ slightly in size: all are centre-cropped to {crop_to[0]}×{crop_to[1]}")
            total, stream = len(paths), capture.iter_images(source, params.max_side, layout)
            target = total  # an image folder: every usable photo is kept
        else:
            if source.stat().st_size == 0:
                raise InputError(f"{source.name} is empty (0 bytes).", "Copy the video again.")
            total, duration = capture.video_length(source)
            if 0 < duration < params.min_duration_s:
                raise InputError(
                    f"{source.name} is only {duration:.1f} s long; at least {params.min_duration_s:g} s are needed.",
                    "Film a slow, full orbit around the object (10–30 s).")
            if total <= 0:
                total = sum(1 for _ in capture.iter_video(source, 64))
            colour = hdr.probe(source)
            if colour.transfer:
                ctx.log.info("%s is HDR video (%s, %s): its frames are mapped to sRGB", source.name, colour.transfer,
                             colour.description)
            stream, target, crop_to = capture.iter_video(source, params.max_side, colour), params.target_frames, None
        with ctx.progress("scoring frames", total) as bar:
            selection = capture.select_frames(
                stream, total, target, params.blur_ratio, params.duplicate_threshold,
                params.dark, params.bright, params.max_clipped, on_frame=bar.advance,
            )
        kept = selection.kept
        if selection.corrupt_files:
            ctx.warn(f"{len(selection.corrupt_files)} corrupt or truncated image(s) left out: "
                     f"{', '.join(selection.corrupt_files[:10])}{' …' if len(selection.corrupt_files) > 10 else ''}")
        ctx.log.info("kept %d of %d frames; rejected %s", len(kept), selection.source_frames, selection.rejected)
        if len(kept) < params.min_frames:
            reasons = {capture.REASONS[k]: v for k, v in selection.rejected.items() if v and k != "not_chosen"}
            raise InputError(
                f"Only {len(kept)} usable frame{'' if len(kept) == 1 else 's'} in {source.name} "
                f"({selection.source_frames} in the "
                f"source; rejected: {reasons or 'none'}); at least {params.min_frames} are needed.",
                "Record a longer, slower orbit around the object in good light (10–30 s), "
                "or add more images.",
            )
        images = ctx.output_dir("images")
        for c in kept:
            cv2.imwrite(str(images / f"{c.stem}.png"), c.image)
        cv2.imwrite(str(ctx.output("contact_sheet.jpg")), capture.contact_sheet([c.image for c in kept]),
                    [cv2.IMWRITE_JPEG_QUALITY, 85])
        height, width = kept[0].image.shape[:2]
        record = {
            "source_kind": kind,
            "frames": [{"file": f"images/{c.stem}.png", "source_index": c.index, "sharpness": round(c.sharpness, 2),
                        **({"turned": 1} if c.turned else {})} for c in kept],
            "width": width,
            "height": height,
            "rejected": [{"file": name, "reason": "corrupt"} for name in selection.corrupt_files],
        }
        ctx.output("frames.json").write_text(json.dumps(record, indent=2))
        sharp = np.array(selection.sharpness)
        return {
            "source_kind": kind,
            "source_frames": selection.source_frames,
            "kept": len(kept),
            "rejected": selection.rejected,
            "corrupt": len(selection.corrupt_files),
            "size": [width, height],
            "sharpness": {"min": float(sharp.min()), "median": float(np.median(sharp)),
                          "max": float(sharp.max())},
            "cropped_to": list(crop_to) if crop_to else None,
            "turned": sum(c.turned for c in kept),
            **({"focal_lengths_mm": {f"{focal:g}": count for focal, count in lenses}} if len(lenses) > 1 else {}),
            **({"hdr": f"{colour.transfer} ({colour.description}), mapped to sRGB"} if colour and colour.transfer
               else {}),
        }

    def _import_posed(self, ctx: StageContext, params: FramesParams,
                      posed: importers.PosedCapture) -> dict[str, Any]:
        """Poses are given: keep every image (no selection), resized, intrinsics scaled to match."""
        for missing in posed.skipped:
            ctx.warn(f"{missing} is listed in transforms.json but missing: skipped")
        entries, kept = [], []
        with ctx.progress("importing posed images", len(posed.images)) as bar:
            for index, item in enumerate(posed.images):
                image = cv2.imread(str(item.path), cv2.IMREAD_COLOR)
                if posed.distortion is not None:
                    image = cv2.undistort(image, item.K, posed.distortion)
                scale = min(1.0, params.max_side / max(image.shape[:2]))
                if scale < 1.0:
                    image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                K = item.K.copy()
                K[:2] *= scale
                name = item.path.stem
                cv2.imwrite(str(ctx.output(f"images/{name}.png")), image)
                if item.mask is not None:
                    mask = cv2.imread(str(item.mask), cv2.IMREAD_GRAYSCALE)
                    mask = cv2.resize(mask, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
                    cv2.imwrite(str(ctx.output(f"masks/{name}.png")), mask)
                entries.append({"file": f"images/{name}.png", "source_index": index, "K": K.tolist(),
                                "cam_from_world": item.cam_from_world.tolist()})
                kept.append(image)
                bar.advance()
        cv2.imwrite(str(ctx.output("contact_sheet.jpg")), capture.contact_sheet(kept),
                    [cv2.IMWRITE_JPEG_QUALITY, 85])
        record = {"source_kind": posed.kind, "frames": entries, "width": kept[0].shape[1],
                  "height": kept[0].shape[0], "skipped": posed.skipped,
                  "unit_from_world": posed.unit_from_world.tolist() if posed.unit_from_world is not None else None}
        ctx.output("frames.json").write_text(json.dumps(record, indent=2))
        return {"source_kind": posed.kind, "source_frames": len(posed.images) + len(posed.skipped),
                "kept": len(kept), "skipped_missing": len(posed.skipped),
                "masks": sum(1 for item in posed.images if item.mask is not None),
                "size": [kept[0].shape[1], kept[0].shape[0]]}

    def report(self, folder: Path, figures: dict[str, Any]) -> list[Section]:
        kept = f"{figures.get('kept')} frames kept of {figures.get('source_frames')}"
        if figures.get("hdr"):
            kept += f"; HDR video, {figures['hdr']}"
        if figures.get("turned"):
            kept += f"; {figures['turned']} photos held the other way turned a quarter to match"
        return [Section("Kept frames", f"<p>{kept}</p>" + image_file(folder / "contact_sheet.jpg", "kept frames"))]
