"""What `capture2mesh batch` shows: a line per finished capture and the summary table."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from capture2mesh.batch.driver import DONE, FAILED, CaptureResult


def print_capture(console: Console, result: CaptureResult) -> None:
    for segment in result.segments:
        for retry in segment["retries"]:
            console.print(f"[yellow]retried[/yellow] [bold]{result.name}[/bold] {segment['stages'][0]}…"
                          f"{segment['stages'][-1]}: its node was lost ({retry['error']})", highlight=False,
                          soft_wrap=True)
    if result.status == DONE:
        ran = ", ".join(result.recomputed) or "nothing (all cached)"
        console.print(f"[green]done[/green] [bold]{result.name}[/bold] ({result.seconds:.0f} s; computed: {ran}) "
                      f"→ {', '.join(result.outputs)}", highlight=False)
    elif result.status == FAILED:
        console.print(f"[red]failed[/red] [bold]{result.name}[/bold] at {result.failed_stage}: {result.error}",
                      highlight=False, soft_wrap=True)


def summary_table(results: list[CaptureResult]) -> Table:
    table = Table(title="batch")
    for column in ("capture", "status", "time", "posed", "faces", "error"):
        table.add_column(column)
    for result in results:
        registered, total = result.figure("poses", "registered"), result.figure("poses", "total")
        table.add_row(result.name, result.status, f"{result.seconds:.0f} s",
                      f"{registered}/{total}" if registered is not None else "",
                      str(result.figure("export", "faces") or ""), result.error or "")
    return table
