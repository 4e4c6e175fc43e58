"""The seed list: one syntax, one parser, for every command option and campaign key that takes seeds.

A **seed list** is comma-separated items, each a seed ``N`` or an upward range ``A-B`` (both ends
included): ``1-20``, ``3``, ``1-5,9,12-13``. Seeds are integers 0 or more, kept in the order given;
an empty list or item, a negative seed, a downward range and a seed named twice are refused, and so
is a list of more than ``MAX_SEEDS`` seeds (a typo such as ``1-100000`` would otherwise queue a day of
runs). Every option and campaign key that takes seeds reads them with ``parse_seed_list``; the
command line's options through ``tools.cli.args.seed_list``.
"""

from __future__ import annotations

import re

from tools.errors import InputError

MAX_SEEDS = 10_000
SEED_LIST_SYNTAX = "seeds 0 or more, comma-separated, each N or an upward range A-B, e.g. 1-20 or 1-5,9"

_ITEM = re.compile(r"(\d+)\s*(?:-\s*(\d+))?", re.ASCII)  # N or A-B (whole item: fullmatch)
_NEGATIVE = re.compile(r"-\s*\d|\d+\s*-\s*-", re.ASCII)  # "-2" or "1--2": a minus sign


class SeedListError(InputError):
    """A seed list that does not parse; the message quotes the text but names no option (the caller
    knows which option or key it came from)."""


def parse_seed_list(text: str) -> list[int]:
    """``"1-3,7,10-11"`` -> ``[1, 2, 3, 7, 10, 11]``: the seeds in the order given, each once."""
    seeds: list[int] = []
    if not text.strip():
        raise SeedListError(f"{text!r}: no seed given ({SEED_LIST_SYNTAX})")
    for part in (p.strip() for p in text.split(",")):
        if not part:
            raise SeedListError(f"{text!r}: an empty item ({SEED_LIST_SYNTAX})")
        # the item is quoted after the list only when the list has more than it
        where = repr(text) if part == text.strip() else f"{text!r}: {part!r}"
        m = _ITEM.fullmatch(part)
        if m is None:
            # a leading '-' is a minus sign, not a range with no start: "-2" is a negative seed
            why = "seeds are 0 or more" if _NEGATIVE.match(part) else "not a seed nor a range A-B"
            raise SeedListError(f"{where}: {why} ({SEED_LIST_SYNTAX})")
        lo = int(m[1])
        hi = int(m[2]) if m[2] is not None else lo
        if hi < lo:
            raise SeedListError(f"{where}: a range runs upwards; write {hi}-{lo}")
        if len(seeds) + (hi - lo + 1) > MAX_SEEDS:
            raise SeedListError(f"{text!r}: more than {MAX_SEEDS} seeds")
        seeds.extend(range(lo, hi + 1))
    seen: set[int] = set()
    for s in seeds:
        if s in seen:
            raise SeedListError(f"{text!r}: seed {s} is named twice")
        seen.add(s)
    return seeds


def format_seed_list(seeds: list[int]) -> str:
    """The shortest seed list naming ``seeds`` in their order: ``[1, 2, 3, 7]`` -> ``"1-3,7"`` (for titles
    and reports; ``parse_seed_list`` reads it back to the same list)."""
    parts: list[str] = []
    i = 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        parts.append(str(seeds[i]) if j == i else f"{seeds[i]}-{seeds[j]}")
        i = j + 1
    return ",".join(parts)
