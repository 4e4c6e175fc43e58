"""The vehicle's install (``pip install .``, the base dependencies alone) runs the app: ``hrc-auv run --help``,
``hrc-auv --help`` and every module of app/ and drivers/ import with the extras' packages refused.

The extras stay installed here (make test installs everything); a meta-path finder in a child process refuses
their top-level modules instead, so the check needs no second venv and no network.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# the extras the vehicle does without (dev and docs are tools, not imports of the project)
RUNTIME_EXTRAS = ("sim", "analysis", "bench", "viz")
# installed only with an extra's package without being named by one: distributed's own engine
ALSO_REFUSED = {"dask"}


def _dist_name(requirement: str) -> str:
    """``"rerun-sdk>=0.20"`` -> ``"rerun-sdk"``: the distribution's name, normalised."""
    m = re.match(r"\s*([A-Za-z0-9._-]+)", requirement)
    assert m, requirement
    return m.group(1).lower().replace("_", "-")


def extras_modules() -> set[str]:
    """Top-level modules of the distributions that only the runtime extras name."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = {_dist_name(r) for r in project["dependencies"]}
    wanted = set(ALSO_REFUSED)
    for extra in RUNTIME_EXTRAS:
        wanted.update({_dist_name(r) for r in project["optional-dependencies"][extra]} - base)
    modules = set()
    for module, dists in packages_distributions().items():
        if not module.startswith("_") and any(d.lower().replace("_", "-") in wanted for d in dists):
            modules.add(module)
    return modules


CHILD = r"""
import contextlib, importlib, importlib.abc, io, json, pkgutil, sys

BLOCKED = set(json.loads(sys.argv[1]))

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name}: not in the base install")
        return None

sys.meta_path.insert(0, Refuse())
out = {}
try:
    import matplotlib  # noqa: F401
    out["blocker"] = "not refused"
except ImportError:
    out["blocker"] = "refused"

from tools.cli import main
for argv in (["run", "--help"], ["--help"]):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    out[" ".join(argv)] = [code, buf.getvalue()]

failed = {}
for pkg in ("app", "drivers"):
    root = importlib.import_module(pkg)
    for info in pkgutil.walk_packages(root.__path__, pkg + "."):
        if info.name.endswith("__main__"):
            continue
        try:
            importlib.import_module(info.name)
        except ImportError as e:
            failed[info.name] = str(e)
out["failed"] = failed
out["loaded"] = sorted({m.split(".")[0] for m in sys.modules} & BLOCKED)
print(json.dumps(out))
"""


def test_extras_modules_are_known() -> None:
    # the refusal below means something only if it names the heavy packages the vehicle must not need
    assert {"matplotlib", "dask", "distributed", "rerun", "tqdm", "filterpy", "pynmeagps"} <= extras_modules()


def test_run_answers_with_the_base_dependencies_alone() -> None:
    blocked = sorted(extras_modules())
    r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(blocked)], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.splitlines()[-1])
    assert out["blocker"] == "refused"
    code, text = out["run --help"]
    assert code == 0 and "--config" in text, text
    code, text = out["--help"]
    assert code == 0 and "run" in text, text
    assert out["failed"] == {}
    assert out["loaded"] == []
