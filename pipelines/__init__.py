"""Pipeline presets: one module per preset, each defining PIPELINE (see capture2mesh.engine.pipeline)."""
