"""An import inside a function says why it is not at the module's top.

Imports belong at the top of a module; one inside a function is kept only for a reason (an optional extra
such as matplotlib or rerun that the vehicle's base install lacks, an import circle, or the start-up of a
subcommand's ``--help``), and that reason is written as a comment on the import's line or the line above.
Consecutive imports of one block share the comment above the first of them.

SCANNED lists the files audited so far. To widen the rule to the whole tree, replace SCANNED by every
``*.py`` under ROOTS (``scanned_files()`` below already walks them; drop the filter).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROOTS = ("app", "drivers", "sim", "tools")

# the audited files (repository-relative); the rest of ROOTS is not checked yet
SCANNED = frozenset({
    "app/main.py", "app/replay.py", "app/viz.py", "app/runlog.py",
    "app/services/nav.py", "app/services/nav_feed.py", "app/services/recorder.py",
    "sim/scenarios.py", "sim/faults.py", "sim/sitl.py",
    "tools/__init__.py", "tools/errors.py",
    *(f"tools/analysis/{n}.py" for n in (
        "__init__", "campaign", "current_bound", "current_sweep", "em_eval", "evaluation", "golden",
        "heading_sweep", "legs", "page", "parallel", "plan_turns", "points", "seeds", "step_response", "tables")),
    *(f"tools/bench/{n}.py" for n in (
        "__init__", "app", "campaign", "em", "filter", "ks", "nmea", "replay", "sim", "sitl", "xbus")),
    *(f"tools/calibration/{n}.py" for n in ("__init__", "heading", "identify", "noise")),
    "tools/captures/__init__.py", "tools/captures/decode.py",
    *(f"tools/cli/{n}.py" for n in (
        "__init__", "__main__", "args", "bench", "calibrate", "calibrate_heading", "campaign", "current_sweep",
        "decode", "demo", "doctor", "em_eval", "evaluate", "gcs", "golden", "identify_current", "ks2d", "live",
        "progress", "replay", "run", "soak", "step_response")),
    *(f"tools/fuzz/{n}.py" for n in ("__init__", "__main__", "engine", "surfaces")),
    *(f"tools/gcs/{n}.py" for n in ("__init__", "client", "session")),
    *(f"tools/harness/{n}.py" for n in ("__init__", "faults", "processes", "progress", "soak", "warmup")),
    *(f"tools/preflight/{n}.py" for n in ("__init__", "checks", "identity", "rows")),
    *(f"tools/runs/{n}.py" for n in ("__init__", "files", "jsonable", "replay")),
})


def scanned_files() -> list[Path]:
    """The files under ROOTS that SCANNED names."""
    return sorted(p for root in ROOTS for p in (REPO / root).rglob("*.py")
                  if p.relative_to(REPO).as_posix() in SCANNED)


def _has_comment(lines: list[str], lineno: int) -> bool:
    """A ``#`` comment on line ``lineno`` (1-based) or the line above (ast drops comments: read the text)."""
    here = lines[lineno - 1]
    above = lines[lineno - 2].strip() if lineno >= 2 else ""
    return "#" in here or above.startswith("#")


def uncommented_function_imports(path: Path) -> list[int]:
    """The lines of the imports inside a function of ``path`` with no reason written beside them."""
    src = path.read_text()
    lines = src.splitlines()
    bad: set[int] = set()
    for fn in ast.walk(ast.parse(src)):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for node in ast.walk(fn):
            for field in ("body", "orelse", "finalbody", "handlers"):
                block = getattr(node, field, None)
                if not isinstance(block, list):
                    continue
                covered = False  # the statement before is an import with its reason
                for stmt in block:
                    if isinstance(stmt, ast.Import | ast.ImportFrom):
                        covered = covered or _has_comment(lines, stmt.lineno)
                        if not covered:
                            bad.add(stmt.lineno)
                    else:
                        covered = False
    return sorted(bad)


def test_scanned_files_exist() -> None:
    """Every name in SCANNED is a file (a moved or renamed one would otherwise drop out of the check)."""
    found = {p.relative_to(REPO).as_posix() for p in scanned_files()}
    assert sorted(SCANNED - found) == []


def test_function_level_imports_say_why() -> None:
    offenders = [f"{p.relative_to(REPO).as_posix()}:{ln}" for p in scanned_files()
                 for ln in uncommented_function_imports(p)]
    assert offenders == [], "imports inside a function with no comment saying why: " + ", ".join(offenders)


def test_the_rule_on_a_sample(tmp_path: Path) -> None:
    """The check itself: a bare one fails, a commented one or one of a commented block passes."""
    sample = tmp_path / "sample.py"
    sample.write_text(
        "def a():\n"
        "    import json\n"                      # 2: no reason
        "def b():\n"
        "    # the extra: loaded when used\n"
        "    import csv\n"
        "    import zlib\n"                      # the block shares the comment above
        "    x = 1\n"
        "    import gzip\n"                      # 8: after a statement, a new block
        "def c():\n"
        "    import bz2  # a circle\n"
        "    if True:\n"
        "        import lzma\n")                 # 12: its own block
    assert uncommented_function_imports(sample) == [2, 8, 12]
