"""The generic engine: stages, pipelines, the content-addressed cache. It knows no stage."""

from capture2mesh.engine.context import StageContext
from capture2mesh.engine.params import runtime, setting
from capture2mesh.engine.pipeline import Pipeline, Step
from capture2mesh.engine.stage import SOURCE, Stage

__all__ = ["SOURCE", "Pipeline", "Stage", "StageContext", "Step", "runtime", "setting"]
