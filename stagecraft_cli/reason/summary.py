"""Human summaries on stderr (rich)."""

from __future__ import annotations

from rich.table import Table

from stagecraft_cli.reason.plan import Plan
from stagecraft_cli.util.console import err_console


def _pct(x: float | None) -> str:
    return "" if x is None else f"{x:.0%}"


def print_summary(plan: Plan, path: str | None) -> None:
    t = Table(title=f"object sets ({plan.mode} mode)", show_lines=False)
    for col in ("", "objects", "episodes", "successes", "rate", "interval"):
        t.add_column(col)
    for r in plan.set_table[:30]:
        mark = "→" if r.chosen else ("★" if r.in_best else "")
        iv = f"{_pct(r.interval[0])}–{_pct(r.interval[1])}" if r.interval else ""
        t.add_row(mark, ", ".join(r.objects), "" if r.episodes is None else str(r.episodes),
                  "" if r.successes is None else str(r.successes), _pct(r.rate), iv)
    if plan.set_table:
        err_console.print(t)
        if len(plan.set_table) > 30:
            err_console.print(f"  … and {len(plan.set_table) - 30} more sets")
    if plan.rule:
        used = f"; fallback {plan.rule.fallback_used}" if plan.rule.fallback_used else ""
        err_console.print(f"rule: {plan.rule.description}{used}", highlight=False)
    err_console.print(f"scene ({plan.scene.source}): {', '.join(plan.scene.objects)}",
                      highlight=False)
    keep = ", ".join(k.name + (" (task)" if k.task_relevant else "") for k in plan.keep)
    err_console.print(f"[green]keep[/]: {keep or '-'}", highlight=False)
    err_console.print(f"[red]remove[/]: {', '.join(r.name for r in plan.remove) or 'nothing'}",
                      highlight=False)
    for w in plan.warnings:
        err_console.print(f"[yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
    if plan.usage and plan.usage.requests:
        u = plan.usage
        err_console.print(f"model {u.model}: {u.requests} requests, {u.images_sent} images, "
                          f"{u.bytes_sent / 1e6:.2f} MB sent, {u.input_tokens} in / "
                          f"{u.output_tokens} out tokens, {u.latency_s:.1f} s", highlight=False)
    if path:
        err_console.print(f"plan written to {path}", highlight=False)
