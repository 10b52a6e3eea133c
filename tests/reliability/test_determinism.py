"""Equal work gives equal bytes: a forced bake re-run changes no output, so export stays cached."""

from __future__ import annotations

import pytest
from rich.console import Console

from capture2mesh.engine.pipeline import load_preset
from capture2mesh.engine.runner import RunOptions, run_pipeline
from tests.reliability.test_setting_limits import BASE, cached_run  # noqa: F401  (the fixture)

pytestmark = pytest.mark.slow


def test_a_forced_bake_writes_the_same_bytes_and_export_is_reused(cached_run):  # noqa: F811
    work, record = cached_run
    configured = load_preset("preview").configure(BASE)
    outcomes = run_pipeline(configured, work, record, RunOptions(force=("bake",), show_progress=False),
                            Console(quiet=True))
    states = {o.name: o.state for o in outcomes}
    assert states["bake"] == "ran" and states["export"] == "cached"
    bake = next(o for o in outcomes if o.name == "bake")
    assert "atlas_s" in bake.manifest["figures"]  # the timings are in the manifest, not in bake.json
