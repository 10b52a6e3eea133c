"""What a stage declares: name, version, typed parameters, inputs, promised outputs, isolation."""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from capture2mesh.engine.context import StageContext

if TYPE_CHECKING:
    from capture2mesh.engine.report import Section

SOURCE = "source"
"""The input name of the user's capture (a video, or a folder of images)."""


class Stage(ABC):
    """One step of a pipeline. Subclasses live in `stages/`, one per file.

    - `inputs` names upstream stages (or SOURCE); their outputs are read through the context.
    - `outputs` lists the relative paths the stage promises; a trailing '/' marks a folder.
    - `isolated` stages run in a child process (pycolmap crashes beside torch; xatlas can
      segfault): a crash there fails the stage, not the whole run.
    """

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str]
    Params: ClassVar[type]
    inputs: ClassVar[tuple[str, ...]] = ()
    outputs: ClassVar[tuple[str, ...]] = ()
    isolated: ClassVar[bool] = False
    gpu: ClassVar[bool] = False
    """Uses a whole GPU when one is present: a batch runs one such stage per GPU at a time."""
    key_figures: ClassVar[tuple[str, ...]] = ()
    """The figures shown in one-line summaries and the status table (all scalars when empty)."""

    @abstractmethod
    def run(self, ctx: StageContext, params: Any) -> dict[str, Any]:
        """Write the promised outputs under `ctx.out` and return figures for the manifest."""

    def report(self, folder: Path, figures: dict[str, Any]) -> list["Section"]:
        """Sections for the run's report.html, drawn from this stage's finished outputs in `folder`."""
        return []

    @classmethod
    def expected_time(cls, params: Any) -> str | None:
        """How long the stage takes with `params` on this machine, in words, for `capture2mesh
        pipelines`; None where the stage cannot say."""
        return None
