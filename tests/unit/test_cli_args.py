"""One seed-list syntax for every command: ``tools.analysis.seeds.parse_seed_list`` and the options built on it.

GIVEN seed lists good and bad, WHEN parsed directly or given to ``evaluate --seeds``/``--ins-seeds``,
``em-eval --train-seeds``/``--test-seeds`` and ``current-sweep --seeds`` (a count), THEN the good ones
read as ranges and lists, and a bad one exits with status 2 before anything is flown, its message naming
the option, quoting the value and saying what is allowed.
"""

from __future__ import annotations

import argparse

import pytest

from tools.analysis.seeds import MAX_SEEDS, SEED_LIST_SYNTAX, SeedListError, format_seed_list, parse_seed_list
from tools.cli import main
from tools.cli.args import seed_list


@pytest.mark.parametrize(("text", "seeds"), [
    ("5", [5]),
    ("0", [0]),
    ("1-3", [1, 2, 3]),
    ("1-3,7,10-11", [1, 2, 3, 7, 10, 11]),
    (" 9 , 2-3 ", [9, 2, 3]),  # the order given is kept, spaces around items are ignored
    ("4-4", [4]),
])
def test_ranges_and_lists_are_read_in_the_order_given(text: str, seeds: list[int]) -> None:
    assert parse_seed_list(text) == seeds


@pytest.mark.parametrize(("text", "why"), [
    ("", "no seed given"),
    ("  ", "no seed given"),
    ("1,", "an empty item"),
    ("1,,2", "an empty item"),
    ("-2", "'-2': seeds are 0 or more"),
    ("3,-2", "'3,-2': '-2': seeds are 0 or more"),
    ("1--2", "seeds are 0 or more"),
    ("3-1", "'3-1': a range runs upwards; write 1-3"),
    ("2,3-1", "'2,3-1': '3-1': a range runs upwards; write 1-3"),
    ("1,1", "seed 1 is named twice"),
    ("1-5,3", "seed 3 is named twice"),
    ("1-", "'1-': not a seed nor a range A-B"),
    ("a", f"'a': not a seed nor a range A-B ({SEED_LIST_SYNTAX})"),
    ("1,a", "'1,a': 'a': not a seed nor a range A-B"),
    ("1.5", "'1.5': not a seed nor a range A-B"),
    ("1 2", "'1 2': not a seed nor a range A-B"),
    (f"0-{MAX_SEEDS}", f"more than {MAX_SEEDS} seeds"),
])
def test_a_bad_list_is_refused_saying_why(text: str, why: str) -> None:
    with pytest.raises(SeedListError) as e:
        parse_seed_list(text)
    msg = str(e.value)
    assert why in msg and msg.startswith(repr(text))
    assert "--" not in msg.replace(text, "")  # the library names no option: the caller does


def test_the_limit_itself_is_allowed() -> None:
    assert len(parse_seed_list(f"1-{MAX_SEEDS}")) == MAX_SEEDS


def test_format_reads_back_to_the_same_list() -> None:
    for seeds in ([1, 2, 3, 7, 10, 11], [5], [3, 2, 1], [0, 2, 3, 4, 9]):
        text = format_seed_list(seeds)
        assert parse_seed_list(text) == seeds
    assert format_seed_list([1, 2, 3, 7, 10, 11]) == "1-3,7,10-11"


def test_as_an_argparse_type_the_error_names_the_option(capsys: pytest.CaptureFixture[str]) -> None:
    p = argparse.ArgumentParser(prog="t")
    p.add_argument("--seeds", type=seed_list, default="1-3")
    assert p.parse_args([]).seeds == [1, 2, 3]  # a string default goes through the parser too
    assert p.parse_args(["--seeds", "4,6-7"]).seeds == [4, 6, 7]
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--seeds", "5-1"])
    assert e.value.code == 2
    assert "argument --seeds: '5-1': a range runs upwards; write 1-5" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# The commands: each refuses in argparse (exit 2) before it loads a config or flies a run
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("argv", "needle"), [
    (["evaluate", "S2", "--seeds", "1-3,2"], "argument --seeds: '1-3,2': seed 2 is named twice"),
    (["evaluate", "S2", "--ins-seeds", "x"], "argument --ins-seeds: 'x': not a seed nor a range A-B"),
    (["em-eval", "--test-seeds", "104-101"], "argument --test-seeds: '104-101': a range runs upwards"),
    (["em-eval", "--train-seeds", "1,1"], "argument --train-seeds: '1,1': seed 1 is named twice"),
    (["current-sweep", "--seeds", "1-3"], "argument --seeds: '1-3': a count of runs per case"),
])
def test_each_command_refuses_a_bad_seed_option_with_status_2(tmp_path, capsys: pytest.CaptureFixture[str],
                                                               argv: list[str], needle: str) -> None:
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert not out.exists()


def test_em_eval_reads_ranges_as_evaluate_does(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    # ranges were refused as "expected comma-separated integers"; now read, the held-out check sees them
    assert main(["em-eval", "--train-seeds", "1-3", "--test-seeds", "3-5", "--out", str(tmp_path / "o")]) == 2
    assert "--test-seeds must be held out: [3] also in --train-seeds" in capsys.readouterr().err


def test_evaluate_reads_ranges_for_ins_seeds(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    # both lists parsed by the one parser: the subset check reports the seeds outside --seeds in its syntax
    assert main(["evaluate", "S2", "--seeds", "1-3", "--ins-seeds", "2-5", "--nav", "mains,ins",
                 "--duration-s", "10", "--out", str(tmp_path / "o")]) == 2
    assert "--ins-seeds: seeds [4, 5] are not in --seeds 1-3" in capsys.readouterr().err
