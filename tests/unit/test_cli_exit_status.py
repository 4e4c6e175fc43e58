"""``tools.cli.main``: one exit-status rule on every path (0 ok, 1 a finding, 2 bad input), returned, not raised.

GIVEN the entry point, WHEN argparse refuses the command line, a subcommand raises ``ToolError``, or a
subcommand returns its own status, THEN ``main`` returns 2, 2 and that status; ``--help`` returns 0.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import pytest

import tools.cli
from tools.cli import EXIT_FINDING, EXIT_OK, EXIT_USAGE, ToolError, main


def test_the_statuses_are_the_documented_numbers() -> None:
    assert (EXIT_OK, EXIT_FINDING, EXIT_USAGE) == (0, 1, 2)


def test_help_returns_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == EXIT_OK
    assert "decode" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "needle"), [
    (["no-such-command"], "invalid choice: 'no-such-command'"),
    ([], "the following arguments are required: COMMAND"),
    (["decode"], "the following arguments are required: PROTOCOL"),
    (["decode", "nmea", "x.log", "--ned"], "unrecognized arguments: --ned"),
])
def test_a_usage_error_returns_2_and_names_it(capsys: pytest.CaptureFixture[str], argv: list[str],
                                              needle: str) -> None:
    assert main(argv) == EXIT_USAGE
    assert needle in capsys.readouterr().err


def _fake(monkeypatch: pytest.MonkeyPatch, func: Callable[[argparse.Namespace], int]) -> None:
    """A subcommand ``fake`` whose run is ``func``, registered as the real ones are."""
    def register(sub: argparse._SubParsersAction) -> None:
        sub.add_parser("fake").set_defaults(func=func)

    monkeypatch.setitem(tools.cli.SUBCOMMANDS, "fake", ("tests.fake", "a test command"))
    monkeypatch.setattr(tools.cli.importlib, "import_module", lambda name: argparse.Namespace(register=register))


def test_a_tool_error_returns_2_with_one_line(monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    def refuse(args: argparse.Namespace) -> int:
        raise ToolError("--x 3: allowed 0-2")

    _fake(monkeypatch, refuse)
    assert main(["fake"]) == EXIT_USAGE
    assert capsys.readouterr().err == "hrc-auv fake: error: --x 3: allowed 0-2\n"


@pytest.mark.parametrize("status", [EXIT_OK, EXIT_FINDING])
def test_the_subcommands_own_status_is_returned(monkeypatch: pytest.MonkeyPatch, status: int) -> None:
    _fake(monkeypatch, lambda args: status)
    assert main(["fake"]) == status
