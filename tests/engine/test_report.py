from __future__ import annotations

import base64
import re

from capture2mesh.engine.report import (
    REPORT,
    Section,
    brief_figures,
    image,
    table,
    write_report,
)
from capture2mesh.engine.runner import stage_status
from tests.engine.toy_stages import Count, Upper

ONE_PIXEL_PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg==")


def test_report_inlines_each_stage_section_and_survives_a_broken_one(harness, monkeypatch):
    def upper_report(self, folder, figures):
        return [Section("Upper text", f"<p>{(folder / 'text.txt').read_text()}</p>" + image(ONE_PIXEL_PNG, alt="dot"))]

    def broken_report(self, folder, figures):
        raise ValueError("no picture today")

    monkeypatch.setattr(Upper, "report", upper_report)
    monkeypatch.setattr(Count, "report", broken_report)
    harness.run()
    configured = harness.pipeline.configure({})
    path = write_report(harness.work, configured, stage_status(harness.work, configured, harness.record),
                        str(harness.source), "toy")
    page = path.read_text()
    assert path == harness.work / REPORT
    assert "HELLO ENGINE WORLD!" in page and "no picture today" in page
    assert re.search(r'<img src="data:image/png;base64,[A-Za-z0-9+/=]+"', page)  # inlined, works offline
    assert "src=\"http" not in page and "src=\"file" not in page
    for stage in ("upper", "count", "slow"):
        assert f"<td>{stage}</td><td>SUCCESS</td>" in page


def test_report_lists_a_failed_stage_with_its_error(harness):
    harness.run()
    configured = harness.pipeline.configure({})
    rows = stage_status(harness.work, configured, harness.record)
    rows[1].update(state="FAILED", error="count broke: the fix is X", folder=None)
    page = write_report(harness.work, configured, rows, None, "toy").read_text()
    assert "<td>count</td><td>FAILED</td>" in page and "count broke: the fix is X" in page


def test_figures_are_rounded_for_reading():
    figures = {"psnr": 26.56583023071289, "samples_per_second": 616258.2, "kept": 47, "unit": "metres",
               "scale": 0.993053480708746}
    assert brief_figures(figures, ()) == ("psnr=26.6, samples_per_second=616258, kept=47, unit=metres, "
                                          "scale=0.993")
    assert "<td>26.6</td>" in table([("psnr", figures["psnr"])])
