"""Shared fixtures: the vehicle config and the compiled plant (compiled once per session)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# MAVLink 2 everywhere, before any test module imports pymavlink (drivers/__init__.py does the same)
os.environ.setdefault("MAVLINK20", "1")

import pytest
from hypothesis import settings

from app.config import Config, load_config
from sim.nldm import Nldm

# CI draws the property tests' examples deterministically (a landing must not hinge on a lucky draw);
# locally they stay random, so new counterexamples keep turning up where someone can look at them
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"


def pytest_sessionstart(session: pytest.Session) -> None:
    """With workers (``make test``: ``-n 3``), compile the numba kernels into their cache once, here, before
    the workers start (xdist starts them in its own, later, sessionstart): on a fresh clone both workers and
    the first SITL and app processes would otherwise compile the same kernels at the same time
    (tools/harness/warmup.py). The warmup inherits this process's environment: under ``make test-portable``
    (``NUMBA_CPU_NAME=generic`` and a ``NUMBA_CACHE_DIR`` of its own) it fills that build's cache, not the
    native one."""
    if hasattr(session.config, "workerinput") or not getattr(session.config.option, "numprocesses", None):
        return
    subprocess.run([sys.executable, "-m", "tools.harness.warmup"], cwd=ROOT, check=False, timeout=600)


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def plant(cfg: Config) -> Nldm:
    return Nldm.from_config(cfg.vehicle)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The slow files first, longest first (``slow(s=N)``: about N seconds on the development machine; a
    file's order within stays as written): ``make test`` hands whole files to its two workers in collection
    order, so the minute-long ones start at once and the many short ones fill in behind them, instead of one
    worker finishing a long file alone at the end."""
    weight: dict[str, float] = {}
    for it in items:
        m = it.get_closest_marker("slow")
        if m is not None:
            f = str(it.path)
            weight[f] = max(weight.get(f, 0.0), float(m.kwargs.get("s", 1.0)))
    items.sort(key=lambda it: -weight.get(str(it.path), 0.0))
