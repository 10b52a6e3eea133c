"""Stages: one module per stage, each a capture2mesh.engine.Stage subclass."""
