"""An import inside a function says why it is not at the module's top.

Imports belong at the top of a module; one inside a function is kept only for a reason (an optional extra
such as matplotlib or rerun that the vehicle's base install lacks, an import circle, or the start-up of a
subcommand's ``--help``), and that reason is written as a comment on the import's line or the line above.
Consecutive imports of one block share the comment above the first of them.

Every ``*.py`` under ROOTS is checked.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROOTS = ("app", "drivers", "sim", "tools")



def scanned_files() -> list[Path]:
    """Every Python file under ROOTS."""
    return sorted(p for root in ROOTS for p in (REPO / root).rglob("*.py") if "__pycache__" not in p.parts)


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


def test_the_scan_sees_the_tree() -> None:
    """The walk finds the packages (a wrong root would pass with nothing scanned)."""
    names = {p.relative_to(REPO).as_posix() for p in scanned_files()}
    assert {"app/main.py", "app/nav/strategy.py", "drivers/autopilot.py", "sim/harness.py",
            "tools/cli/__init__.py"} <= names and len(names) > 150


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
