"""``hrc-auv check-plan``: the front-end's lines and exit status on the shipped plans."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.cli import main

MISSIONS = Path(__file__).resolve().parents[2] / "config" / "missions"


def test_the_lawnmower_crossovers_are_flown_as_loops(capsys: pytest.CaptureFixture[str]) -> None:
    """GIVEN the 6-line survey (800 m lines, 300 m apart) WHEN checked in the planning current THEN exit 0: a line
    per corner, and one per 300 m crossover, too short for its two 183 m fillets, flown as a loop of the full
    radius (its length and its reach beyond the lines' ends)."""
    assert main(["check-plan", str(MISSIONS / "lawnmower.plan")]) == 0
    out = capsys.readouterr().out.splitlines()
    loops = [line for line in out if "flown as a loop" in line]
    assert len(loops) == 5 and loops[0] == ("item 2: the leg from item 1 is 300 m, shorter than the 366 m its two "
                                            "fillets need: flown as a loop of radius 183 m outside it (887 m long, "
                                            "out to 334 m from the plan)")
    assert sum("fillet radius" in line for line in out) == 10 and not any("make it at least" in line for line in out)
    assert out[-1] == "every leg long enough for its fillets (10 corners, 5 crossings flown as loops)"


def test_without_loops_the_lawnmower_crossovers_are_too_short(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """GIVEN loops off (a profile with guidance.loop_turns false) THEN exit 1, one line per 300 m crossover
    naming the shortest leg that works."""
    prof = tmp_path / "no_loops.toml"
    prof.write_text("[guidance]\nloop_turns = false\n")
    assert main(["check-plan", str(MISSIONS / "lawnmower.plan"), "--profile", str(prof)]) == 1
    out = capsys.readouterr().out.splitlines()
    short = [line for line in out if "make it at least" in line]
    assert len(short) == 5 and short[0].startswith("item 2: the leg from item 1 is 300 m")
    assert out[-1] == "5 leg(s) too short for their fillets"


def test_a_plan_with_room_for_its_fillets_passes(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-plan", str(MISSIONS / "demo.plan")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("every leg long enough") and "turn +45 deg" in out[0]


def test_a_known_current_is_used_instead_of_the_planning_one(capsys: pytest.CaptureFixture[str]) -> None:
    """A still sea (0 m/s given) needs smaller fillets than the planning current in any direction."""
    assert main(["check-plan", str(MISSIONS / "demo.plan"), "--current-speed-mps", "0", "--current-dir-deg", "0"]) == 0
    calm = capsys.readouterr().out
    assert main(["check-plan", str(MISSIONS / "demo.plan")]) == 0
    assert calm != capsys.readouterr().out


@pytest.mark.parametrize("argv", [["nope.plan"], ["demo.plan", "--current-speed-mps", "0.2"]])
def test_bad_input_is_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    argv = [str(MISSIONS / argv[0]), *argv[1:]]
    assert main(["check-plan", *argv]) == 2
    assert "check-plan" in capsys.readouterr().err
