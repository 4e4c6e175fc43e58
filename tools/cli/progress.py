"""A progress bar on stderr for the front-ends, fed by a library's ``progress(n)`` callback.

The bar opens at the first call (a library calls ``progress(0)`` once its worker processes are started, so
they are forked before the bar's monitor thread exists) and closes with the ``with`` block.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterator
from typing import Any

from tqdm import tqdm


class Bar:
    """``Bar(total=..., desc=..., unit=..., quiet=...)`` as a ``progress(n)`` callable and context manager;
    the keywords are tqdm's. ``quiet``: no bar; otherwise tqdm shows it on a terminal only (``disable=None``)."""

    def __init__(self, *, quiet: bool = False, **kw: Any) -> None:
        self.kw: dict[str, Any] = {"file": sys.stderr, "disable": True if quiet else None, **kw}
        self.bar: tqdm | None = None

    def open(self) -> tqdm:
        """The tqdm bar itself (opened now if not yet), for a caller that drives it directly."""
        if self.bar is None:
            self.bar = tqdm(**self.kw)
        return self.bar

    def __call__(self, n: int = 1) -> None:
        bar = self.open()
        if n:
            bar.update(n)

    def write(self, text: str) -> None:
        """A line above the bar (the bar redrawn below it)."""
        self.open().write(text, file=sys.stderr)

    def postfix(self, **kw: Any) -> None:
        self.open().set_postfix(**kw)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> Bar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def em_bar(iterations: int, staged: bool, quiet: bool) -> Iterator[Callable[[Any], None]]:
    """A bar over EM's iterations (``tools.calibration.noise.run_em``'s ``progress``): the iteration, the
    stage, the log-likelihood and its gain."""
    total = iterations * (2 if staged else 1)
    with Bar(total=total, desc="EM", unit="it", quiet=quiet,
             bar_format="{desc}: {n_fmt}/{total_fmt} it |{bar}| {elapsed}<{remaining}{postfix}") as bar:
        def progress(p: Any) -> None:
            tq = bar.open()
            if p.iteration > tq.n:
                tq.update(p.iteration - tq.n)
            tq.set_postfix_str(f"stage {p.stage}, log-likelihood {p.loglik:.6g}"
                               + ("" if math.isinf(p.gain) else f", gain {p.gain:.3g}"))

        yield progress
