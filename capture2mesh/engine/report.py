"""`<work>/report.html`: one self-contained page (images inlined, viewable offline) per work
directory: per-stage timings and key figures, then each finished stage's own sections
(`Stage.report`). A section that fails to render is shown as such and never fails the run."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

from capture2mesh.engine.pipeline import Configured

REPORT = "report.html"

# Marks the page once every image has loaded, so that a headless browser can check it.
_IMAGE_CHECK = """<script>
window.addEventListener('load', () => {
  const images = [...document.images];
  const ok = images.filter(i => i.complete && i.naturalWidth > 0).length;
  document.body.dataset.images = ok + '/' + images.length;
  images.filter(i => !(i.complete && i.naturalWidth > 0)).forEach(i => i.classList.add('broken'));
});
</script>"""

_STYLE = """<style>
body { font-family: system-ui, sans-serif; margin: 2rem auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5rem; } h2 { font-size: 1.15rem; border-bottom: 1px solid #ddd; padding-bottom: .2rem; }
table { border-collapse: collapse; font-size: .9rem; }
td, th { padding: .2rem .6rem; border-bottom: 1px solid #eee; text-align: left; }
img { max-width: 100%; border: 1px solid #ddd; } img.broken { outline: 3px solid red; }
.grid { display: flex; flex-wrap: wrap; gap: .5rem; } .grid figure { margin: 0; }
figcaption { font-size: .8rem; color: #666; }
.failed { color: #a00; }
</style>"""


@dataclass
class Section:
    title: str
    body: str  # HTML


def image(data: bytes, mime: str = "image/png", alt: str = "", caption: str | None = None) -> str:
    """An inlined image (a data: URI), optionally captioned."""
    source = f"data:{mime};base64,{base64.b64encode(data).decode()}"
    tag = f'<img src="{source}" alt="{html.escape(alt)}">'
    return f"<figure>{tag}<figcaption>{html.escape(caption)}</figcaption></figure>" if caption else tag


def image_file(path: Path, alt: str = "", caption: str | None = None) -> str:
    mime = "image/jpeg" if path.suffix.lower() in (".jpg", ".jpeg") else "image/png"
    return image(path.read_bytes(), mime, alt, caption)


def shown(value: Any) -> str:
    """A figure as a person reads it: floats to 3 significant digits (26.6, 0.993), whole above 1000."""
    if isinstance(value, float) and not isinstance(value, bool):
        return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.3g}"
    return str(value)


def table(rows: Iterable[Iterable[Any]], header: Iterable[str] | None = None) -> str:
    head = "<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr>" if header else ""
    body = "".join("<tr>" + "".join(f"<td>{html.escape(shown(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table>{head}{body}</table>"


def brief_figures(figures: dict[str, Any], names: tuple[str, ...]) -> str:
    """`name=value` for the stage's key figures (every scalar when it names none), rounded for reading."""
    chosen = names or tuple(k for k, v in figures.items() if isinstance(v, (int, float, str)))
    return ", ".join(f"{k}={shown(figures[k])}" for k in chosen if k in figures)


def write_report(workdir: Path, configured: list[Configured], stages: list[dict[str, Any]],
                 source: str | None, preset: str) -> Path:
    """`stages` are the rows of `stage_status` (state, folder, duration, figures per stage)."""
    rows, sections = [], []
    by_name = {item.name: item for item in configured}
    for row in stages:
        item = by_name[row["stage"]]
        duration = f"{row['duration_s']:.1f} s" if row.get("duration_s") is not None else ""
        summary = row.get("error") or brief_figures(row.get("figures", {}), item.stage.key_figures)
        rows.append((row["stage"], row["state"], duration, row.get("peak_rss_mb") or "", summary))
        if row["state"] != "SUCCESS" or not row.get("folder"):
            continue
        try:
            sections += item.stage.report(Path(row["folder"]), row.get("figures", {}))
        except Exception as error:  # a report section must never fail the run
            sections.append(Section(item.name, f'<p class="failed">This section could not be drawn: '
                                               f"{html.escape(type(error).__name__)}: {html.escape(str(error))}</p>"))
    total = sum(r.get("duration_s") or 0 for r in stages)
    made = datetime.now(timezone.utc).isoformat(timespec="seconds")
    page = [
        "<!doctype html><html><head><meta charset='utf-8'><title>capture2mesh report</title>",
        _STYLE, _IMAGE_CHECK, "</head><body>",
        f"<h1>capture2mesh report</h1><p>{html.escape(source or '')} · preset {html.escape(preset)} · "
        f"written {made} · {total:.0f} s of stage time</p>",
        "<h2>Stages</h2>", table(rows, ("stage", "state", "time", "peak MB", "figures")),
    ]
    for section in sections:
        page += [f"<h2>{html.escape(section.title)}</h2>", section.body]
    page.append("</body></html>")
    path = workdir / REPORT
    temporary = path.with_name(f".{REPORT}.partial")
    try:
        temporary.write_text("\n".join(page))
        temporary.replace(path)
    finally:
        temporary.unlink(missing_ok=True)  # a full disk leaves no half-written page behind
    return path
