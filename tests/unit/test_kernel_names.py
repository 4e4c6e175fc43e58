"""The compiled kernels of app/nav index every state, parameter, input, counter and work row by name.

A bare number in a subscript (``prm[12]``, ``F[2, 4]``, ``P[:, 0]``, ``prm[17 + a]``) hides which slot it is
and breaks silently when a layout changes; the enums (``Prm``, ``E``, ``BPrm``, ``S``, ``InsIdx``, ...) say it,
and numba takes their members as compile-time constants. This scans every ``numba.njit`` function under
app/nav and fails naming file:line of each subscript holding an integer literal. Allowed, and only these:

- ``.shape[k]``: an array's dimension, not a slot;
- ``i + 1``, ``t - 1``, ``n - 1``: a neighbour of a computed index (a loop's next or previous step).

Shapes in calls (``np.zeros((3, 3))``) are not subscripts and are not scanned.
"""

from __future__ import annotations

import ast
from pathlib import Path

NAV = Path(__file__).resolve().parents[2] / "app" / "nav"


def _is_jit(fn: ast.FunctionDef) -> bool:
    return any("jit" in ast.unparse(d) for d in fn.decorator_list)


def _neighbour(node: ast.AST) -> bool:
    """``expr + 1`` or ``expr - 1`` with a non-literal ``expr``."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add | ast.Sub)
            and isinstance(node.right, ast.Constant) and node.right.value == 1
            and not isinstance(node.left, ast.Constant))


def _is_shape(node: ast.AST) -> bool:
    return (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute)
            and node.value.attr == "shape")


def _bare_literals(index: ast.AST) -> list[ast.Constant]:
    """Integer literals in a subscript's index, less the allowed neighbour offsets and ``.shape[k]``."""
    allowed = {id(n.right) for n in ast.walk(index) if _neighbour(n)}
    allowed |= {id(c) for n in ast.walk(index) if _is_shape(n) for c in ast.walk(n.slice)}
    return [n for n in ast.walk(index) if isinstance(n, ast.Constant) and type(n.value) is int
            and id(n) not in allowed]


def bare_subscripts(path: Path, root: Path = NAV.parents[1]) -> list[str]:
    """``file:line: source`` (relative to ``root``) of each subscript with a bare number inside the njit
    functions of ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    lines = path.read_text().splitlines()
    out = []
    for fn in ast.walk(tree):
        if not (isinstance(fn, ast.FunctionDef) and _is_jit(fn)):
            continue
        for node in ast.walk(fn):
            if not isinstance(node, ast.Subscript):
                continue
            if _is_shape(node):
                continue
            if _bare_literals(node.slice):
                out.append(f"{path.relative_to(root)}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    return sorted(set(out), key=lambda s: (s.split(":")[0], int(s.split(":")[1])))


def kernel_modules() -> list[Path]:
    return sorted(p for p in NAV.rglob("*.py") if "njit" in p.read_text())


def test_the_scan_finds_the_kernel_modules() -> None:
    names = {p.name for p in kernel_modules()}
    assert {"mains.py", "baseline.py", "kfcore.py", "vdnm.py", "model3dof.py", "ins.py"} <= names, names


def test_no_kernel_indexes_by_a_bare_number() -> None:
    found = [hit for p in kernel_modules() for hit in bare_subscripts(p)]
    assert not found, "bare numeric subscripts in app/nav kernels (index by an enum member):\n" + "\n".join(found)


def test_the_scan_flags_what_it_should(tmp_path: Path) -> None:
    src = tmp_path / "k.py"
    src.write_text("import numba\n@numba.njit\ndef k(prm, P, F, x, t):\n"
                   "    a = prm[12]\n    F[2, 4] = 1.0\n    P[:, 0] = 0.0\n    b = prm[17 + t]\n"
                   "    c = x[t - 1] + x[t + 1] + x.shape[0] + P[F.shape[1] - 1, t]\n"
                   "def not_a_kernel(v):\n    return v[3]\n")
    hits = bare_subscripts(src, tmp_path)
    assert [h.split(":")[1] for h in hits] == ["4", "5", "6", "7"], hits
