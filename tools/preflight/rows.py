"""A doctor's row: a check, its status (OK / WARN / FAIL), what was measured and, for what is wrong, the fix in
words; and the table a field engineer reads."""

from __future__ import annotations

from dataclasses import dataclass

OK, WARN, FAIL = "OK", "WARN", "FAIL"


@dataclass
class Row:
    check: str
    status: str
    value: str
    fix: str = ""


def table(rows: list[Row]) -> str:
    """The rows as the terminal shows them, each fix under its row, and the verdict last."""
    w_check = max(len(r.check) for r in rows)
    w_status = 4
    lines = [f"{'check':<{w_check}}  {'':<{w_status}}  measured (-> the fix)", "-" * (w_check + 60)]
    for r in rows:
        lines.append(f"{r.check:<{w_check}}  {r.status:<{w_status}}  {r.value}")
        if r.fix:
            lines.append(f"{'':<{w_check}}  {'':<{w_status}}  -> {r.fix}")
    n_fail = sum(r.status == FAIL for r in rows)
    n_warn = sum(r.status == WARN for r in rows)
    lines.append("-" * (w_check + 60))
    lines.append("ready to dive" if not n_fail and not n_warn else
                 f"{n_fail} FAIL, {n_warn} WARN" + (": not ready" if n_fail else ": read the warnings"))
    return "\n".join(lines)
