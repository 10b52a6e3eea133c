"""The commands around a run: `example` (a capture with ground truth), `marker` (a printable scale
marker), `eval` (the paper's mesh metrics) and `psnr` (held-out PSNR of a trained model)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Callable, Optional

import typer
from rich.table import Table

from capture2mesh import writable
from capture2mesh.cli.app import Session, guarded
from capture2mesh.errors import InputError


@guarded
def example(
    ctx: typer.Context,
    out_dir: Path = typer.Argument(..., help="Folder to write the example capture into."),
    frames: int = typer.Option(60, help="Number of video frames."),
    width: int = typer.Option(320, help="Frame width in pixels."),
    height: int = typer.Option(240, help="Frame height in pixels."),
    seed: int = typer.Option(0, help="Random seed (same seed, same capture)."),
    mesh: Optional[Path] = typer.Option(None,
                                        help="A textured mesh (OBJ/PLY/GLB) to render instead of the procedural "
                                             "object."),
    mesh_up: str = typer.Option("y", help="The mesh file's up axis: y (glTF, most OBJ exports) or z (many scans)."),
    supersample: int = typer.Option(2, help="Antialiasing: rays per pixel along each axis."),
    marker_size: float = typer.Option(0.0, "--marker-size", min=0.0, max=2.0,
                                      help="Lay a printed marker this wide (scene units = metres) beside the object."),
    marker_pattern: str = typer.Option("aruco4x4", "--marker-pattern", help="The marker's pattern: aruco4x4, "
                                       "aruco5x5, aruco6x6 or apriltag36h11."),
    marker_id: int = typer.Option(0, "--marker-id", min=0, help="The marker's id in its pattern."),
) -> None:
    """Render the bundled example capture: an orbit video of a textured object, with ground truth."""
    from capture2mesh.synthetic.render import ExampleSpec, render_example
    from capture2mesh.synthetic.scene import MESH_UP_AXES

    session: Session = ctx.obj
    if frames < 2 or width < 16 or height < 16 or width % 2 or height % 2 or supersample < 1:
        raise InputError("Bad example size.", "Use --frames ≥ 2 and even --width/--height ≥ 16.")
    if mesh is not None and not mesh.exists():
        raise InputError(f"The mesh {mesh} does not exist.", "Check the path.")
    if mesh_up not in MESH_UP_AXES:
        raise InputError(f"--mesh-up {mesh_up} is not an axis this command knows.", "Use --mesh-up y or --mesh-up z.")
    _check_marker(marker_pattern, marker_id)
    spec = ExampleSpec(frames=frames, width=width, height=height, seed=seed,
                       mesh=str(mesh) if mesh else None, mesh_up=mesh_up, supersample=supersample,
                       marker_size=marker_size, marker_pattern=marker_pattern, marker_id=marker_id)
    temporary = out_dir.with_name(f".{out_dir.name}.partial")
    shutil.rmtree(temporary, ignore_errors=True)
    try:
        with _frame_progress(session, frames) as tick:
            render_example(temporary, spec, on_frame=tick)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    if out_dir.exists():
        shutil.rmtree(out_dir)
    temporary.rename(out_dir)
    session.console.print(f"[bold green]wrote[/bold green] {out_dir / 'video.mp4'} and its ground truth")


def _check_marker(pattern: str, marker_id: int) -> None:
    import cv2

    from capture2mesh.capture.marker import PATTERNS

    if pattern not in PATTERNS:
        raise InputError(f"Unknown marker pattern '{pattern}'.", f"Use one of: {', '.join(PATTERNS)}.")
    count = cv2.aruco.getPredefinedDictionary(PATTERNS[pattern]).bytesList.shape[0]
    if marker_id >= count:
        raise InputError(f"Pattern {pattern} has ids 0 to {count - 1}, not {marker_id}.",
                         "Choose an id in that range.")


@guarded
def marker(
    ctx: typer.Context,
    out: Path = typer.Argument(..., help="The PDF to write (an A4 sheet)."),
    size: float = typer.Option(0.1, "--size", min=0.02, max=0.18, help="The black square's side in metres (fits A4)."),
    pattern: str = typer.Option("aruco4x4", "--pattern", help="aruco4x4, aruco5x5, aruco6x6 or apriltag36h11."),
    marker_id: int = typer.Option(0, "--id", min=0, help="The marker's id in its pattern."),
) -> None:
    """Write a printable marker sheet: with it in view, `run --marker-size` exports in real metres."""
    from capture2mesh.capture.marker import write_sheet

    session: Session = ctx.obj
    _check_marker(pattern, marker_id)
    if out.suffix.lower() != ".pdf":
        raise InputError(f"{out} is not a .pdf file.", "Name the sheet e.g. marker.pdf.")
    writable.check_file(out, "OUT")
    temporary = out.with_name(f".{out.name}.partial")
    write_sheet(temporary, pattern, marker_id, size)
    temporary.replace(out)
    session.console.print(f"[bold green]wrote[/bold green] {out}: print it at 100 %, then run with "
                          f"--marker-size {size:g}", highlight=False)


@guarded
def evaluate_mesh(
    ctx: typer.Context,
    mesh: Path = typer.Argument(..., help="The mesh to grade (PLY/OBJ/GLB); use the raw mesh for unmasked CD."),
    gt: Path = typer.Option(..., "--gt", help="Ground truth: a mesh or a point cloud (PLY)."),
    cameras: Optional[Path] = typer.Option(None, "--cameras",
                                           help="cameras_sphere.npz or a NeuS/DTU folder: enables masked CD and "
                                                "Noise%."),
    masks: Optional[Path] = typer.Option(None, "--masks",
                                         help="Mask folder, one per camera in name order [default: the folder's "
                                              "mask/]."),
    space: str = typer.Option("unit", "--space",
                              help="With --cameras: 'unit' (mesh in the normalized sphere, moved to world units by "
                                   "scale_mat, DTU layout) or 'world'."),
    downsample: float = typer.Option(0.2, "--downsample",
                                     help="Sampling spacing (DTU: 0.2 mm; for unit-sphere scenes about 0.002)."),
    max_dist: float = typer.Option(20.0, "--max-dist",
                                   help="Distances beyond this are dropped, not clamped (DTU: 20 mm; unit scenes about "
                                        "0.2)."),
    tau: float = typer.Option(1.0, "--tau", help="F-score threshold, in the same units."),
    dilation: int = typer.Option(12, "--dilation", help="Mask dilation in pixels before culling."),
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
) -> None:
    """Grade a mesh with the paper's metrics: Chamfer (DTU protocol), F-score, masked CD, Noise%."""
    from capture2mesh.evaluation.evaluate import evaluate

    session: Session = ctx.obj
    for path, what in ((mesh, "mesh"), (gt, "ground truth")):
        if not path.exists():
            raise InputError(f"The {what} {path} does not exist.", "Check the path.")
    if space not in ("unit", "world"):
        raise InputError(f"Bad --space '{space}'.", "Use 'unit' or 'world'.")
    report = evaluate(mesh, gt, cameras, masks, space, downsample, max_dist, tau, dilation)
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    table = Table(title=f"{mesh.name} vs {gt.name}")
    for column in ("metric", "unmasked", "masked"):
        table.add_column(column)
    for key in ("accuracy", "completeness", "overall", "precision", "recall", "fscore"):
        masked = report.get("masked") or {}
        table.add_row(key, f"{report['unmasked'][key]:.4f}", f"{masked[key]:.4f}" if key in masked else "")
    if "noise_percent" in report:
        table.add_row("Noise% (faces / area)", f"{report['noise_percent']:.2f} / {report['noise_percent_area']:.2f}",
                      "")
    session.console.print(table)


@guarded
def psnr(
    ctx: typer.Context,
    work: Path = typer.Option(..., "--work", "-w", help="Work directory of a run that finished training."),
    masks: Optional[Path] = typer.Option(None, "--masks",
                                         help="Masks by frame name, for the masked PSNR [default: the capture's own, "
                                              "if any]."),
    max_side: int = typer.Option(160, "--max-side", help="Held-out frames are rendered at this longest side."),
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
) -> None:
    """PSNR of the trained model on its held-out frames: whole frame, and masked where masks exist."""
    from capture2mesh.evaluation.psnr import held_out_psnr
    from capture2mesh.neural.device import resolve_device

    session: Session = ctx.obj
    if masks is not None and not masks.is_dir():
        raise InputError(f"The mask folder {masks} does not exist.", "Pass a folder of masks named like the frames.")
    report = held_out_psnr(work, masks, max_side, resolve_device("auto"))
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    masked = (f", masked {report['psnr_masked']:.2f} dB over {report['masked_views']} views"
              if report["psnr_masked"] else "")
    session.console.print(f"held-out PSNR {report['psnr']:.2f} dB over {report['held_out_views']} views{masked}",
                          highlight=False)


class _frame_progress:
    """A progress bar over rendered frames; yields a callable that advances it."""

    def __init__(self, session: Session, total: int):
        from rich.progress import Progress

        self.progress = Progress(console=session.console, transient=True, disable=session.quiet)
        self.total = total

    def __enter__(self) -> Callable[[int], None]:
        self.progress.start()
        task = self.progress.add_task("rendering example", total=self.total)
        return lambda _index: self.progress.advance(task)

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()
