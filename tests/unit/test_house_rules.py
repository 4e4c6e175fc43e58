"""The house's rules, checked on the source tree (no behaviour: the layout and the wording of the code).

- The repository explains itself: nothing in it cites a document that is not in it (the design notes, the
  specification, the facts sheet or issue numbers of the tracker the product was built from, or a path out of
  the clone). ``SPEC.toml`` is the campaign command's own metavar, and stays.
- Tests call libraries; the command line is tested through the dispatcher (``tools.cli.main`` and its exit
  statuses) and the argparse types (``tools.cli.args``), never by importing a front-end module.
- A library refuses input in its own terms: no module outside ``tools/cli`` raises or imports the front-ends'
  option-worded ``ToolError``, or words a refusal as a command-line option (``"--seeds ..."``).
- No two test modules share a basename (the test folders are not packages).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("app", "drivers", "sim", "tools", "tests", "config", "docs", ".ci")
TOP_FILES = ("README.md", "Makefile", "pyproject.toml", "mkdocs.yml")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".yml", ".yaml", ".plan", ".service", ".txt", ".cfg", ""}
# the hook that refuses such citations in the docs names them itself
NOT_SCANNED = {Path("docs/hooks.py"), Path("tests/unit/test_house_rules.py")}

CITATION = re.compile(r"(?<!campaign/)\bSPEC\b(?!\.toml|/)|\bDESIGN(?:\.md)?\b|facts\.md"
                      r"|\b[Ii]ssues? #?\d+|\.\./shared\b")


def _text_files() -> list[Path]:
    files = [ROOT / f for f in TOP_FILES]
    for top in SOURCES:
        for p in sorted((ROOT / top).rglob("*")):
            if p.is_file() and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts:
                files.append(p)
    return [f for f in files if f.relative_to(ROOT) not in NOT_SCANNED]


def test_nothing_cites_a_document_outside_the_repository() -> None:
    hits = []
    for f in _text_files():
        for n, line in enumerate(f.read_bytes().decode("utf-8", "replace").splitlines(), 1):
            if CITATION.search(line):
                hits.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)


def test_the_citation_pattern_catches_what_it_must() -> None:
    for cited in ("see SPEC 14", "DESIGN.md section 3", "as in facts.md", "issue 13's work", "Issue #22",
                  "../shared/data"):
        assert CITATION.search(cited), cited
    for fine in ("hrc-auv campaign SPEC.toml", "out/campaign/SPEC/results.csv", "(default out/campaign/SPEC)",
                 "the design of the filter"):
        assert not CITATION.search(fine), fine


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def _front_ends() -> set[str]:
    return {f"tools.cli.{p.stem}" for p in (ROOT / "tools" / "cli").glob("*.py")
            if p.stem not in ("__init__", "__main__", "args")}


def test_no_test_imports_a_front_end() -> None:
    front = _front_ends()
    assert "tools.cli.evaluate" in front and "tools.cli.run" in front  # the scan sees the front-ends
    hits = [f"{t.relative_to(ROOT)}:{n}: {name}" for t in sorted((ROOT / "tests").rglob("*.py"))
            for n, name in _imports(t) if name in front or any(name.startswith(f + ".") for f in front)]
    assert not hits, "tests call the libraries; only the dispatcher tools.cli.main is the command line:\n" + \
        "\n".join(hits)


def test_no_library_refuses_input_in_command_line_words() -> None:
    libraries = [p for p in sorted((ROOT / "tools").rglob("*.py"))
                 if "cli" not in p.relative_to(ROOT / "tools").parts and "__pycache__" not in p.parts]
    assert len(libraries) > 30
    hits = []
    for p in libraries:
        for n, name in _imports(p):
            if name == "tools.cli.ToolError" or name.startswith("tools.cli"):
                hits.append(f"{p.relative_to(ROOT)}:{n}: imports {name}")
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Raise) and node.exc is not None:
                text = ast.unparse(node.exc)
                if re.search(r"""\(f?['"]--[a-z]""", text):
                    hits.append(f"{p.relative_to(ROOT)}:{node.lineno}: {text[:90]}")
    assert not hits, "\n".join(hits)


def test_no_two_test_modules_share_a_name() -> None:
    """The test folders are not packages: pytest imports each module by its basename, and a second module of the
    same name anywhere under tests/ is an import-mismatch error that fails make test."""
    seen: dict[str, Path] = {}
    for p in sorted((ROOT / "tests").rglob("test_*.py")):
        assert p.name not in seen, f"{p.relative_to(ROOT)} and {seen[p.name].relative_to(ROOT)} share a name"
        seen[p.name] = p
    assert len(seen) > 100
