"""The command line's app and what its commands share: the session, the error guard, the preset
and product resolution, and the size options. The commands live in the other modules of this
package and are registered on `app` by `capture2mesh.cli`.

Exit codes: 0 ok, 1 a stage failed, 2 bad usage or bad input, 130 interrupted.
"""

from __future__ import annotations

import functools
import signal
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import typer
from rich.console import Console

from capture2mesh import __version__
from capture2mesh.engine.pipeline import Configured, Pipeline, load_preset, parse_overrides
from capture2mesh.errors import EXIT_INTERRUPTED, EXIT_STAGE_FAILED, InputError, UserFacingError

app = typer.Typer(
    name="capture2mesh",
    help="Turn a phone video of an object into a VR-ready mesh (Hi-NeuS, no masks).\n\n"
         "Exit codes: 0 ok, 1 a stage failed, 2 bad usage or input, 130 interrupted.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@dataclass
class Session:
    console: Console
    verbose: bool = False
    quiet: bool = False


def _version(value: bool) -> None:
    if value:
        typer.echo(f"capture2mesh {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    ctx: typer.Context,
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Show tracebacks and more detail."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Only errors and the final result."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    ctx.obj = Session(console=Console(), verbose=verbose, quiet=quiet)


def guarded(command: Callable[..., None]) -> Callable[..., None]:
    """Turn errors into one clear paragraph and an exit code (traceback only with --verbose)."""

    @functools.wraps(command)
    def wrapper(ctx: typer.Context, *args: Any, **kwargs: Any) -> None:
        session: Session = ctx.obj
        errors = Console(stderr=True)
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            command(ctx, *args, **kwargs)
        except UserFacingError as error:
            errors.print(f"[bold red]error[/bold red] {error.paragraph()}", highlight=False, soft_wrap=True)
            raise typer.Exit(error.exit_code)
        except KeyboardInterrupt:
            errors.print("[bold yellow]interrupted[/bold yellow] Finished stages are kept; "
                         "run the same command again to resume.")
            raise typer.Exit(EXIT_INTERRUPTED)
        except (typer.Exit, typer.Abort):
            raise
        except Exception as error:  # an unexpected failure outside a stage
            if session.verbose:
                errors.print(traceback.format_exc(), highlight=False)
            errors.print(f"[bold red]error[/bold red] {type(error).__name__}: {error} "
                         "(run with --verbose for the traceback)", highlight=False)
            raise typer.Exit(EXIT_STAGE_FAILED)
        finally:
            signal.signal(signal.SIGTERM, previous)

    return wrapper


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def default_preset() -> str:
    """full where CUDA is available, else preview."""
    import importlib.util

    if importlib.util.find_spec("torch") is not None:
        import torch

        if torch.cuda.is_available():
            return "full"
    return "preview"


@dataclass(frozen=True)
class ChosenPreset:
    """A preset with the user's overrides applied: its stages configured, its products known."""

    name: str
    pipeline: Pipeline
    overrides: dict[str, dict[str, str]]
    configured: list[Configured]

    def product(self, suffix: str) -> tuple[str, str]:
        """(stage, artifact) that a file with this suffix is copied from, or a clear refusal."""
        products = self.pipeline.products
        if suffix.lower() not in products:
            offered = ", ".join(sorted(products)) or "none yet"
            raise InputError(
                f"Preset '{self.name}' cannot write '{suffix or 'suffix-less'}' files (it ends at stage "
                f"'{self.configured[-1].name}'; it writes: {offered}).",
                "Choose one of those suffixes for --out or --formats, or leave --out out: the artifacts are in "
                "the work directory.")
        return products[suffix.lower()]


def choose_preset(preset: Optional[str], settings: list[str]) -> ChosenPreset:
    """The named preset (default: `default_preset()`), configured with --set's STAGE.PARAM=VALUE."""
    name = preset or default_preset()
    pipeline = load_preset(name)
    overrides = parse_overrides(settings)
    return ChosenPreset(name, pipeline, overrides, pipeline.configure(overrides))


def format_suffixes(formats: str) -> list[str]:
    """'glb, USDZ' → ['.glb', '.usdz']."""
    return [f".{item.strip().lower().lstrip('.')}" for item in formats.split(",") if item.strip()]


def _size_option(flag: str, what: str) -> Any:
    return typer.Option(None, flag, min=0.0, help=f"{what} in metres: the export is scaled to it.")


HEIGHT = _size_option("--height", "The object's measured height")
WIDTH = _size_option("--width", "The long side of its footprint")
DEPTH = _size_option("--depth", "The short side of its footprint")
MARKER_SIZE = typer.Option(None, "--marker-size", min=0.0,
                           help="The printed marker's black square side in metres (`capture2mesh marker`).")


MINUTES = typer.Option(None, "--minutes", min=0.5, max=10_000,
                       help="Train for about this many minutes on this machine: the step count is fitted to it.")


def option_overrides(height: Optional[float] = None, width: Optional[float] = None, depth: Optional[float] = None,
                     marker_size: Optional[float] = None, minutes: Optional[float] = None) -> list[str]:
    """--height/--width/--depth/--marker-size/--minutes as the --set overrides they stand for."""
    values = {"export.height_m": height, "export.width_m": width, "export.depth_m": depth,
              "scale.marker_size_m": marker_size, "train.minutes": minutes}
    return [f"{name}={value}" for name, value in values.items() if value is not None]


def output_targets(out: Optional[Path], formats: Optional[str]) -> list[Path]:
    """The files `run` writes: --out, or one per --formats suffix beside it."""
    if formats is None:
        return [out] if out is not None else []
    if out is None:
        raise InputError("--formats needs --out to name the files.", "Add e.g. --out toy.glb --formats glb,usdz.")
    return [out.with_suffix(suffix) for suffix in format_suffixes(formats)]
