"""Walk a configured pipeline over a work directory: reuse what is cached, run what is not.

Cache key of a stage = sha256 of (name, version, cache-relevant parameters, the content digests of
its upstream outputs, and for stages reading the capture: the capture's content digest). A stage
is reused when `<work>/<stage>/<key[:12]>/` holds a SUCCESS manifest whose outputs still match.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from rich.console import Console

from capture2mesh.engine import params as params_mod
from capture2mesh.engine.context import PROGRESS
from capture2mesh.engine.digest import json_digest, tree_digest
from capture2mesh.engine.execute import KEY_CHARS, TMP_PREFIX, StageJob, run_stage
from capture2mesh.engine.lock import WorkdirLock, pid_alive
from capture2mesh.engine.manifest import read_json, verified_manifest, write_json_atomic
from capture2mesh.engine.pipeline import Configured
from capture2mesh.engine.stage import SOURCE
from capture2mesh.errors import InputError

RUN_RECORD = "run.json"


@dataclass
class RunOptions:
    until: str | None = None
    from_stage: str | None = None
    force: tuple[str, ...] = ()
    threads: int = 0
    show_progress: bool = True


@dataclass
class StageOutcome:
    name: str
    state: str  # "cached" or "ran"
    key: str
    folder: Path
    manifest: dict[str, Any]
    key_figures: tuple[str, ...] = ()


@dataclass
class RunRecord:
    """What `<work>/run.json` remembers: enough to re-run one stage or show status later."""

    source: str | None
    preset: str
    overrides: dict[str, dict[str, str]]
    keys: dict[str, str] = field(default_factory=dict)

    def save(self, workdir: Path) -> None:
        write_json_atomic(workdir / RUN_RECORD, self.__dict__)

    @staticmethod
    def load(workdir: Path) -> "RunRecord":
        data = read_json(workdir / RUN_RECORD)
        if data is None:
            raise InputError(
                f"{workdir} is not a capture2mesh work directory (no {RUN_RECORD}).",
                "Run `capture2mesh run INPUT --work DIR` first, or pass the right --work.",
            )
        return RunRecord(**data)


def stage_folder(workdir: Path, name: str, key: str) -> Path:
    return workdir / name / key[:KEY_CHARS]


def _clean_interrupted(workdir: Path) -> None:
    """Remove temporary folders left by a killed run (called while holding the lock)."""
    for leftover in workdir.glob(f"*/{TMP_PREFIX}*"):
        shutil.rmtree(leftover, ignore_errors=True)


def _stage_key(item: Configured, upstream: dict[str, dict], source_digest: str | None) -> tuple[str, dict]:
    record: dict[str, Any] = {
        "inputs": {name: upstream[name]["key"] for name in item.stage.inputs if name != SOURCE},
    }
    ingredients: dict[str, Any] = {
        "stage": item.name,
        "version": item.stage.version,
        "params": params_mod.cache_relevant(item.params),
        "inputs": {name: json_digest(upstream[name]["outputs"])
                   for name in item.stage.inputs if name != SOURCE},
    }
    if SOURCE in item.stage.inputs:
        ingredients["source"] = source_digest
        record["source_digest"] = source_digest
    return json_digest(ingredients), record


def source_digest_of(source: Path | None) -> str | None:
    if source is None:
        return None
    if not source.exists():
        raise InputError(f"The input {source} does not exist.", "Check the path and try again.")
    return tree_digest(source)


def run_pipeline(
    configured: list[Configured],
    workdir: Path,
    record: RunRecord,
    options: RunOptions,
    console: Console,
    on_stage: Callable[[StageOutcome], None] | None = None,
    only: str | None = None,
    on_finish: Callable[[], None] | None = None,
) -> list[StageOutcome]:
    """Run the stages in order (or just `only`, which is then always recomputed). `on_finish` is
    called at the end, ended well or not, while the run still holds the work directory's lock (a
    refused run never calls it)."""
    names = [item.name for item in configured]
    for flag, value in (("--until", options.until), ("--from", options.from_stage), ("stage", only)):
        if value is not None and value not in names:
            raise InputError(f"Unknown stage '{value}' for {flag}.", f"Stages: {', '.join(names)}.")
    for value in options.force:
        if value not in names:
            raise InputError(f"Unknown stage '{value}' for --force.", f"Stages: {', '.join(names)}.")
    source = Path(record.source) if record.source else None
    outcomes: list[StageOutcome] = []
    with WorkdirLock(workdir):
        try:
            _run_locked(configured, workdir, record, options, console, on_stage, only, source, outcomes)
        finally:
            if on_finish is not None:
                on_finish()
    return outcomes


def _run_locked(configured: list[Configured], workdir: Path, record: RunRecord, options: RunOptions,
                console: Console, on_stage: Callable[[StageOutcome], None] | None, only: str | None,
                source: Path | None, outcomes: list[StageOutcome]) -> None:
    """The body of `run_pipeline`, under the lock: each stage reused or run; `outcomes` filled in order."""
    names = [item.name for item in configured]
    _clean_interrupted(workdir)
    digest = source_digest_of(source) if any(SOURCE in c.stage.inputs for c in configured) else None
    upstream: dict[str, dict] = {}
    recompute_rest = False
    for item in configured:
        key, key_record = _stage_key(item, upstream, digest)
        folder = stage_folder(workdir, item.name, key)
        recompute_rest = recompute_rest or item.name == options.from_stage
        forced = recompute_rest or item.name in options.force or item.name == only
        manifest = None if forced else verified_manifest(folder, key, item.stage.outputs)
        if manifest is None and only is not None and item.name != only:
            raise InputError(
                f"Stage '{only}' needs the artifacts of '{item.name}', which are missing or "
                "out of date.",
                f"Run `capture2mesh run` (or `--until {only}`) on this work directory first.",
            )
        record.keys[item.name] = key
        record.save(workdir)
        if manifest is not None:
            outcome = StageOutcome(item.name, "cached", key, folder, manifest, item.stage.key_figures)
        else:
            job = StageJob(
                stage=item.stage, params=item.params, key=key, final_dir=folder,
                source=source if SOURCE in item.stage.inputs else None,
                upstream={n: upstream[n]["folder"] for n in item.stage.inputs if n != SOURCE},
                record=key_record, threads=options.threads, show_progress=options.show_progress,
            )
            manifest = run_stage(job, console)
            outcome = StageOutcome(item.name, "ran", key, folder, manifest, item.stage.key_figures)
        upstream[item.name] = {"key": key, "outputs": manifest["outputs"], "folder": folder}
        outcomes.append(outcome)
        if on_stage:
            on_stage(outcome)
        if item.name in (options.until, only):
            # Later stages were not checked against these upstream outputs: forget their keys
            # so that status does not call an out-of-date result current.
            for later in names[names.index(item.name) + 1:]:
                record.keys.pop(later, None)
            record.save(workdir)
            break


def stage_status(workdir: Path, configured: list[Configured], record: RunRecord) -> list[dict[str, Any]]:
    """One row per stage: state, key, duration, figures; read from the manifests on disk."""
    rows = []
    for item in configured:
        key = record.keys.get(item.name)
        row: dict[str, Any] = {"stage": item.name, "version": item.stage.version, "key": key,
                               "state": "NOT_RUN", "folder": None, "duration_s": None, "figures": {}}
        if key:
            folder = stage_folder(workdir, item.name, key)
            failed = folder.with_name(f"failed-{key[:KEY_CHARS]}")
            manifest = read_json(folder / "manifest.json") or read_json(failed / "manifest.json")
            if manifest:
                row.update(state=manifest.get("state"), duration_s=manifest.get("duration_s"),
                           figures=manifest.get("figures", {}), error=manifest.get("error"),
                           peak_rss_mb=manifest.get("peak_rss_mb"),
                           folder=str(folder if (folder / "manifest.json").exists() else failed))
                if manifest.get("state") == "SUCCESS" and not verified_manifest(
                        folder, key, item.stage.outputs):
                    row["state"] = "INVALID"
            else:
                row.update(_running(folder.parent, key))
        rows.append(row)
    return rows


def _running(stage_dir: Path, key: str) -> dict[str, Any]:
    """RUNNING, the run's pid and the step's progress, for a stage a live run is computing now."""
    for folder in stage_dir.glob(f"{TMP_PREFIX}{key[:KEY_CHARS]}-*"):
        pid = folder.name.rsplit("-", 1)[1]
        manifest = read_json(folder / "manifest.json")
        if manifest is None or not pid.isdigit() or not pid_alive(int(pid)):
            continue
        return {"state": "RUNNING", "pid": int(pid), "started": manifest.get("started"),
                "progress": read_json(folder / PROGRESS), "folder": str(folder)}
    return {}
