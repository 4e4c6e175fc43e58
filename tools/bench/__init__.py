"""The benchmarks of ``hrc-auv bench NAME``: each figure a ratio against a reference timed in the same run (the
machine is shared and noisy; never a timed test).

Each bench module ``tools/bench/NAME.py`` has an ``Options`` dataclass (its parameters, each with its help in
the field's metadata: the front-end makes the command-line options from them) and ``run(opts, say, note)``,
which hands its report's lines to ``say`` and its progress notes to ``note`` (the front-end prints them to
stdout and stderr) and returns the exit status (1 when the bench's own check failed). A parameter it cannot
take is a ``BenchError``, named as the field is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import field
from typing import Any

from tools.errors import InputError

Say = Callable[[str], None]


class BenchError(InputError):
    """A bench parameter out of its range (named by its field), or an input the bench needs that is missing."""


def option(default: Any, help: str | None = None, *, hidden: bool = False) -> Any:
    """A bench parameter: its default, its one-line help, and whether the command line hides it (a parameter
    the bench passes to its own child process)."""
    return field(default=default, metadata={"help": help, "hidden": hidden})
