"""The fuzz corpus (``tests/data/fuzz/<surface>/``, kept by ``make fuzz``'s ``--save`` and ``--update-corpus``)
replayed through its surface: every input that once crashed something and every input that reached a rare
branch gives, without an uncaught exception, the outcome recorded beside it in ``expected.json`` (the refusal
and its type, the counters that moved). A crash that comes back, a refusal that turns into an acceptance, or a
bad frame no longer counted fails here."""

from __future__ import annotations

import json

import pytest

from tools.fuzz.surfaces import BY_NAME, CORPUS, Outcome

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

CASES = [(d.name, name, exp) for d in sorted(CORPUS.iterdir()) if d.is_dir() and (d / "expected.json").is_file()
         for name, exp in sorted(json.loads((d / "expected.json").read_text()).items())]


def test_every_surface_has_a_corpus() -> None:
    """Each surface of ``make fuzz`` keeps inputs here, and every refusal kind is represented somewhere."""
    have = {s for s, _, _ in CASES}
    assert have == set(BY_NAME), f"surfaces without a corpus: {sorted(set(BY_NAME) - have)}"
    kinds = {exp["kind"] for _, _, exp in CASES}
    assert kinds == {"ok", "refused", "counted"}
    for surface in BY_NAME:
        files = {p.name for p in (CORPUS / surface).iterdir() if p.name != "expected.json"}
        recorded = {n for s, n, _ in CASES if s == surface}
        assert files == recorded, f"{surface}: files without an expected outcome: {sorted(files - recorded)}"


@pytest.mark.parametrize(("surface", "name", "expected"), CASES, ids=[f"{s}/{n}" for s, n, _ in CASES])
def test_corpus_input_gives_its_recorded_outcome(surface: str, name: str, expected: dict[str, str]) -> None:
    """GIVEN a kept input WHEN it goes through its surface THEN no exception escapes and the outcome (ok, the
    documented refusal, the counters that moved) is the one recorded."""
    got = BY_NAME[surface].run((CORPUS / surface / name).read_bytes())
    assert isinstance(got, Outcome)
    assert (got.kind, got.detail) == (expected["kind"], expected["detail"]), got.reason
