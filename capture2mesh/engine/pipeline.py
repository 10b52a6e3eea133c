"""A pipeline: stages in order, their parameters, and which artifact is the user's product.

Presets live in `pipelines/` (installed as `capture2mesh.pipelines`), one module per preset, each
defining `PIPELINE`. `--set stage.param=value` overrides any parameter from the command line.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any

from capture2mesh.engine import params as params_mod
from capture2mesh.engine.stage import SOURCE, Stage
from capture2mesh.errors import InputError


@dataclass(frozen=True)
class Step:
    stage: type[Stage]
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Pipeline:
    name: str
    description: str
    steps: tuple[Step, ...]
    products: dict[str, tuple[str, str]] = field(default_factory=dict)
    """Output file suffix (".glb") → (stage, relative artifact path) copied to `--out`."""

    def stage_names(self) -> list[str]:
        return [step.stage.name for step in self.steps]

    def configure(self, overrides: dict[str, dict[str, str]] | None = None) -> list["Configured"]:
        """Instantiate every stage with preset values plus overrides; check the wiring."""
        overrides = dict(overrides or {})
        unknown = set(overrides) - set(self.stage_names())
        if unknown:
            raise InputError(
                f"Unknown stage(s) in --set: {', '.join(sorted(unknown))}.",
                f"Stages of preset '{self.name}': {', '.join(self.stage_names())}.",
            )
        configured: list[Configured] = []
        seen = {SOURCE}
        for step in self.steps:
            missing = [name for name in step.stage.inputs if name not in seen]
            if missing:
                raise ValueError(
                    f"Pipeline '{self.name}': stage '{step.stage.name}' needs {missing}, "
                    "which no earlier stage provides."
                )
            values = {**step.params, **overrides.get(step.stage.name, {})}
            built = params_mod.build(step.stage.Params, values, step.stage.name)
            configured.append(Configured(step.stage(), built))
            seen.add(step.stage.name)
        return configured


@dataclass
class Configured:
    stage: Stage
    params: Any

    @property
    def name(self) -> str:
        return self.stage.name


def parse_overrides(pairs: list[str]) -> dict[str, dict[str, str]]:
    """['frames.target_frames=80', ...] → {'frames': {'target_frames': '80'}}."""
    result: dict[str, dict[str, str]] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        stage, dot, name = key.strip().partition(".")
        if not sep or not dot or not stage or not name:
            raise InputError(
                f"Cannot read --set '{pair}'.", "Write it as STAGE.PARAM=VALUE, e.g. frames.target_frames=80."
            )
        result.setdefault(stage, {})[name] = value.strip()
    return result


def presets() -> dict[str, Pipeline]:
    """Every preset module in capture2mesh.pipelines, by name."""
    package = importlib.import_module("capture2mesh.pipelines")
    found = {}
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"capture2mesh.pipelines.{info.name}")
        pipeline = getattr(module, "PIPELINE", None)
        if isinstance(pipeline, Pipeline):
            found[pipeline.name] = pipeline
    return found


def load_preset(name: str) -> Pipeline:
    available = presets()
    if name not in available:
        raise InputError(f"Unknown preset '{name}'.", f"Available presets: {', '.join(sorted(available))}.")
    return available[name]
