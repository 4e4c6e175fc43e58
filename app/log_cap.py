"""The cap on the run folders (``log.max_total_mib``): at each start of ``hrc-auv run`` without ``--out`` the
oldest run folders in ``log.runs_dir`` are deleted until the others take at most the cap.

A run folder is a direct subfolder of ``runs_dir`` that holds one of the files the app writes there
(``run.tlog``, ``app.log``, ``config.json``): anything else in the folder is never touched, so a mistyped
``runs_dir`` cannot empty a home folder. "Oldest" is by the folder's last change (its last file written, at
the run's end), not by name: a run folder given another name with ``--out`` sorts by when it ran too. The
cap is applied at start only (a run is never cut while it records): the run starting comes on top of it.
"""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

MIB = 1024 * 1024
RUN_MARKERS = ("run.tlog", "app.log", "config.json")


@dataclass(frozen=True)
class RunFolder:
    path: Path
    bytes: int
    changed: float  # st_mtime of the folder (an entry created or removed: the run's last file, at its end)


@dataclass(frozen=True)
class PruneResult:
    kept: tuple[RunFolder, ...]
    deleted: tuple[RunFolder, ...]
    failed: tuple[tuple[RunFolder, str], ...]  # could not be deleted, and why

    @property
    def kept_bytes(self) -> int:
        return sum(r.bytes for r in self.kept)


def folder_bytes(path: Path) -> int:
    """Bytes of the regular files under ``path`` (symlinks not followed, unreadable entries skipped)."""
    total = 0
    for root, _dirs, files in os.walk(path, onerror=lambda _e: None):
        for name in files:
            try:
                st = os.lstat(os.path.join(root, name))
            except OSError:
                continue
            if not os.path.islink(os.path.join(root, name)):
                total += st.st_size
    return total


def run_folders(runs_dir: Path, exclude: Path | None = None) -> list[RunFolder]:
    """The run folders in ``runs_dir`` (module docstring), oldest first; ``exclude``: the run starting now."""
    out: list[RunFolder] = []
    try:
        entries = list(runs_dir.iterdir())
    except OSError:
        return out
    skip = exclude.resolve() if exclude is not None else None
    for p in entries:
        try:
            if p.is_symlink() or not p.is_dir() or (skip is not None and p.resolve() == skip):
                continue
            if not any((p / m).is_file() for m in RUN_MARKERS):
                continue
            out.append(RunFolder(p, folder_bytes(p), p.stat().st_mtime))
        except OSError:
            continue
    out.sort(key=lambda r: (r.changed, r.path.name))
    return out


def prune_runs(runs_dir: Path, max_total_mib: float, exclude: Path | None = None) -> PruneResult:
    """Delete the oldest run folders until the rest take at most ``max_total_mib`` (0: no cap, nothing
    deleted), and say so on this module's logger (the journal on the vehicle, and the new run's app.log)."""
    runs = run_folders(runs_dir, exclude)
    if max_total_mib <= 0:
        return PruneResult(tuple(runs), (), ())
    cap = max_total_mib * MIB
    total = sum(r.bytes for r in runs)
    deleted: list[RunFolder] = []
    failed: list[tuple[RunFolder, str]] = []
    kept = list(runs)
    while kept and total > cap:
        r = kept.pop(0)
        try:
            shutil.rmtree(r.path)
        except OSError as e:
            failed.append((r, str(e)))
            log.warning("log cap: could not delete the old run %s (%.1f MiB): %s", r.path, r.bytes / MIB, e)
            continue
        total -= r.bytes
        deleted.append(r)
    kept_t = tuple(sorted([f for f, _ in failed] + kept, key=lambda r: (r.changed, r.path.name)))
    if deleted:
        log.info("log cap: deleted the %d oldest run folder(s) in %s (%s; %.1f MiB) to stay within %g MiB; "
                 "%d kept, %.1f MiB", len(deleted), runs_dir, ", ".join(r.path.name for r in deleted),
                 sum(r.bytes for r in deleted) / MIB, max_total_mib, len(kept_t), total / MIB)
    else:
        log.info("log cap: %d run folder(s) in %s take %.1f MiB of the %g MiB cap; none deleted", len(kept_t),
                 runs_dir, total / MIB, max_total_mib)
    if total > cap:
        log.warning("log cap: %s still holds %.1f MiB, over the %g MiB cap (folders that could not be deleted)",
                    runs_dir, total / MIB, max_total_mib)
    return PruneResult(kept_t, tuple(deleted), tuple(failed))
