"""The `capture2mesh` command: the app and its shared helpers in `app.py`, the commands in the
other modules, each registered here by name."""

from __future__ import annotations

from capture2mesh.cli import batch, running, tools
from capture2mesh.cli.app import app
from capture2mesh.engine.lock import die_with_the_starter

for name, command in (("run", running.run), ("stage", running.stage), ("status", running.status),
                      ("pipelines", running.list_pipelines), ("batch", batch.batch), ("example", tools.example),
                      ("marker", tools.marker), ("eval", tools.evaluate_mesh), ("psnr", tools.psnr)):
    app.command(name)(command)

__all__ = ["app", "main"]


def main() -> None:
    die_with_the_starter()
    app()
