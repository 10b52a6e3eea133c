"""The commands that run a preset and look at its work directory: `run`, `stage`, `status`, `pipelines`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Callable, List, Optional

import typer
from rich.console import Console
from rich.table import Table

from capture2mesh import writable
from capture2mesh.cli.app import (
    DEPTH,
    HEIGHT,
    MARKER_SIZE,
    MINUTES,
    WIDTH,
    Session,
    choose_preset,
    guarded,
    option_overrides,
    output_targets,
)
from capture2mesh.engine import params as params_mod
from capture2mesh.engine.context import progress_text
from capture2mesh.engine.manifest import write_json_atomic
from capture2mesh.engine.pipeline import load_preset, parse_overrides, presets
from capture2mesh.engine.report import REPORT, brief_figures, write_report
from capture2mesh.engine.runner import RunOptions, RunRecord, StageOutcome, run_pipeline, stage_status
from capture2mesh.errors import InputError


def _print_outcome(session: Session) -> Callable[[StageOutcome], None]:
    def show(outcome: StageOutcome) -> None:
        if session.quiet:
            return
        brief = brief_figures(outcome.manifest.get("figures", {}), outcome.key_figures)
        mark = "[dim]cached[/dim]" if outcome.state == "cached" else "[green]done[/green]"
        duration = outcome.manifest.get("duration_s", 0)
        session.console.print(f"{mark} [bold]{outcome.name}[/bold] ({duration:.1f} s) {brief}",
                              highlight=False)
    return show


def _on_stage(session: Session, summary: Optional[Path], header: dict) -> Callable[[StageOutcome], None]:
    """Print each finished stage; with --summary also rewrite the summary file after each one, so
    that it tells which stages finished even when a later one fails."""
    show, finished = _print_outcome(session), []

    def on_stage(outcome: StageOutcome) -> None:
        show(outcome)
        if summary is not None:
            finished.append({"stage": outcome.name, "state": outcome.state, "key": outcome.key,
                             "duration_s": outcome.manifest.get("duration_s"),
                             "figures": outcome.manifest.get("figures", {})})
            write_json_atomic(summary, dict(header, stages=finished))
    return on_stage


@guarded
def run(
    ctx: typer.Context,
    input: Path = typer.Argument(..., help="A video (mp4/mov) or a folder of images."),
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="Where to write the result; the suffix picks the format."),
    work: Optional[Path] = typer.Option(None, "--work", "-w",
                                        help="Work directory with the stage cache [default: ./capture2mesh-work/<input "
                                             "name>]."),
    preset: Optional[str] = typer.Option(None, "--preset", "-p",
                                         help="Pipeline preset [default: full with a GPU, else preview]."),
    set_: List[str] = typer.Option([], "--set", help="Override a parameter: STAGE.PARAM=VALUE (repeatable)."),
    until: Optional[str] = typer.Option(None, "--until", help="Stop after this stage."),
    from_stage: Optional[str] = typer.Option(None, "--from", help="Recompute this stage and every stage after it."),
    force: List[str] = typer.Option([], "--force",
                                    help="Recompute this stage (repeatable); later stages re-run only if its outputs "
                                         "changed."),
    threads: int = typer.Option(0, "--threads",
                                help="Threads per stage (0 = all cores). Not part of the cache key: neither the poses "
                                     "nor a CPU training depend on it."),
    formats: Optional[str] = typer.Option(None, "--formats",
                                          help="Several formats at once, e.g. glb,usdz,ply,obj: written beside --out "
                                               "with those suffixes."),
    summary: Optional[Path] = typer.Option(None, "--summary",
                                           help="Also write a JSON summary of this run (per stage: cached or ran, key, "
                                                "duration, figures)."),
    height: Optional[float] = HEIGHT,
    width: Optional[float] = WIDTH,
    depth: Optional[float] = DEPTH,
    marker_size: Optional[float] = MARKER_SIZE,
    minutes: Optional[float] = MINUTES,
) -> None:
    """Run the whole pipeline on a capture, reusing every stage whose inputs did not change."""
    session: Session = ctx.obj
    if not input.exists():
        raise InputError(f"The input {input} does not exist.", "Check the path and try again.")
    chosen = choose_preset(preset, [*set_, *option_overrides(height, width, depth, marker_size, minutes)])
    targets = output_targets(out, formats)
    names = [item.name for item in chosen.configured]
    for target in targets:
        made_by = chosen.product(target.suffix)[0]
        if until in names and names.index(until) < names.index(made_by):
            raise InputError(f"--out {target} is made by the '{made_by}' stage, which --until {until} does not reach.",
                             f"Leave out --out (the artifacts are in the work directory), or --until {until}.")
        writable.check_file(target, "--out")
    workdir = work or Path("capture2mesh-work") / input.stem
    writable.check_folder(workdir, "--work")
    record = RunRecord(source=str(input.resolve()), preset=chosen.name, overrides=chosen.overrides)
    options = RunOptions(until=until, from_stage=from_stage, force=tuple(force), threads=threads,
                         show_progress=not session.quiet)
    reports: list[Optional[Path]] = []
    outcomes: dict[str, StageOutcome] = {}
    show = _on_stage(session, summary, {"workdir": str(workdir), "preset": chosen.name})

    def on_stage(outcome: StageOutcome) -> None:
        outcomes[outcome.name] = outcome
        show(outcome)

    configured = chosen.configured
    run_pipeline(configured, workdir, record, options, session.console, on_stage=on_stage,
                 on_finish=lambda: reports.append(_write_report(session, workdir, configured, record)))
    report = reports[0] if reports else None
    for target in targets:
        stage, artifact = chosen.product(target.suffix)
        produced = workdir / stage / record.keys[stage][:12] / artifact
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(produced, target)
        session.console.print(f"[bold green]wrote[/bold green] {target}")
    size_note = outcomes["export"].manifest.get("figures", {}).get("size_note") if "export" in outcomes else None
    if size_note:  # said at the end too, where a cached run would not repeat the stage's warning
        session.console.print(f"[yellow]{size_note[0].upper() + size_note[1:]}.[/yellow]", highlight=False)
    if report is not None:
        session.console.print(f"report: {report}")
    session.console.print(f"work directory: {workdir}  (see `capture2mesh status --work {workdir}`)")


@guarded
def stage(
    ctx: typer.Context,
    name: str = typer.Argument(..., help="The stage to re-run."),
    work: Path = typer.Option(..., "--work", "-w", help="Work directory of an earlier `run`."),
    set_: List[str] = typer.Option([], "--set", help="Override a parameter: STAGE.PARAM=VALUE (repeatable)."),
    threads: int = typer.Option(0, "--threads", help="Threads (0 = all cores)."),
) -> None:
    """Re-run exactly one stage on an existing work directory (its upstream must be cached)."""
    session: Session = ctx.obj
    record = RunRecord.load(work)
    merged = {k: dict(v) for k, v in record.overrides.items()}
    for stage_name, values in parse_overrides(set_).items():
        merged.setdefault(stage_name, {}).update(values)
    configured = load_preset(record.preset).configure(merged)
    record.overrides = merged
    options = RunOptions(threads=threads, show_progress=not session.quiet)
    reports: list[Optional[Path]] = []
    run_pipeline(configured, work, record, options, session.console, on_stage=_print_outcome(session), only=name,
                 on_finish=lambda: reports.append(_write_report(session, work, configured, record)))
    report = reports[0] if reports else None
    if report is not None:
        session.console.print(f"report: {report}")


@guarded
def status(
    ctx: typer.Context,
    work: Path = typer.Option(..., "--work", "-w", help="Work directory of an earlier `run`."),
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
) -> None:
    """Show each stage's state, cache key, duration and key figures."""
    session: Session = ctx.obj
    record = RunRecord.load(work)
    configured = load_preset(record.preset).configure(record.overrides)
    rows = stage_status(work, configured, record)
    stage_types = {item.name: item.stage for item in configured}
    if as_json:
        report = str(work / REPORT) if (work / REPORT).exists() else None
        typer.echo(json.dumps({"workdir": str(work), "preset": record.preset, "source": record.source,
                               "stages": rows, "report": report}, indent=2, default=str))
        return
    table = Table(title=f"{work} (preset {record.preset})")
    for column in ("stage", "state", "key", "duration", "peak MB", "figures"):
        table.add_column(column)
    for row in rows:
        figures = (_running_text(row) if row["state"] == "RUNNING"
                   else brief_figures(row["figures"], stage_types[row["stage"]].key_figures))
        duration = f"{row['duration_s']:.1f} s" if row["duration_s"] is not None else ""
        table.add_row(row["stage"], row["state"], (row["key"] or "")[:12], duration,
                      str(row.get("peak_rss_mb") or ""), figures)
    session.console.print(table)
    if (work / REPORT).exists():
        session.console.print(f"report: {work / REPORT}")


def _running_text(row: dict) -> str:
    """`pid 123: training 400/1600, 1m20s elapsed, about 4m00s left` for a running stage."""
    progress = row.get("progress")
    return f"pid {row['pid']}: {progress_text(progress)}" if progress else f"pid {row['pid']}"


def _write_report(session: Session, workdir: Path, configured: list, record: RunRecord) -> Optional[Path]:
    """Rewrite the work directory's report.html; a report that cannot be written is a warning."""
    if not (workdir / "run.json").exists():
        return None
    try:
        return write_report(workdir, configured, stage_status(workdir, configured, record), record.source,
                            record.preset)
    except Exception as error:  # the report must never hide the run's own result
        Console(stderr=True).print(f"[yellow]warning[/yellow] report.html not written: {error}", highlight=False)
        return None


@guarded
def list_pipelines(
    ctx: typer.Context,
    as_json: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
) -> None:
    """List the presets with their stages and parameters."""
    session: Session = ctx.obj
    data = {}
    for name, pipeline in sorted(presets().items()):
        configured = pipeline.configure()
        times = {item.name: item.stage.expected_time(item.params) for item in configured}
        data[name] = {"description": pipeline.description, "products": sorted(pipeline.products),
                      "expected": {stage: text for stage, text in times.items() if text},
                      "stages": [{"stage": step.stage.name, "version": step.stage.version,
                                  "summary": step.stage.summary, "isolated": step.stage.isolated,
                                  "params": [dict(row, value=step.params.get(row["name"], row["default"]))
                                             for row in params_mod.describe(step.stage.Params)]}
                                 for step in pipeline.steps]}
    if as_json:
        typer.echo(json.dumps(data, indent=2, default=str))
        return
    for name, info in data.items():
        expected = "; ".join(f"{stage} {text}" for stage, text in info["expected"].items())
        table = Table(title=f"preset {name}: {info['description']}" + (f" Expected: {expected}." if expected else ""),
                      show_lines=False)
        for column in ("stage.param", "value", "type", "range", "cache", "help"):
            table.add_column(column)
        for stage_info in info["stages"]:
            for row in stage_info["params"]:
                table.add_row(f"{stage_info['stage']}.{row['name']}", str(row["value"]), row["type"],
                              row["range"], _cache_column(row), row["help"])
        session.console.print(table)


def _cache_column(row: dict) -> str:
    """Whether a parameter is in the cache key: yes, no, or only while a switch is on."""
    if not row["invalidates_cache"]:
        return "no"
    return f"if {row['only_if']}" if row["only_if"] else "yes"
