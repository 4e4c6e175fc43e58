"""``hrc-auv report``: one run on one self-contained page, from a SITL app log without truth (the golden log)
and from a ``simulate`` folder with its truth."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tools.analysis.golden import GOLDEN, unpack
from tools.cli import main

FIGURES = {"paths.png", "error.png", "heading_rudder.png", "depth_plane.png", "current.png", "vdnm_open_loop.png"}


def report_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["report", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def check_page(out: Path) -> str:
    page = (out / "report.html").read_text()
    # self-contained: every image embedded, nothing fetched from anywhere
    assert not re.search(r"(src|href)=[\"'](?!data:)", page)
    assert page.count('src="data:image/png;base64,') == len(FIGURES)
    for section in ("The run", "Table 6 analogue", "Errors against", "The current identified onboard",
                    "The mission", "Failsafes and link events", "Figures"):
        assert section in page, section
    md = (out / "report.md").read_text()
    assert "## Table 6 analogue" in md and all(f"]({f})" in md for f in FIGURES)
    assert {p.name for p in out.glob("*.png")} == FIGURES
    return page


def test_an_app_log_without_truth_is_judged_against_the_gps(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    log = unpack(GOLDEN, tmp_path / "run")
    r = report_json(capsys, str(log), "--out", str(tmp_path / "rep"))
    page = check_page(tmp_path / "rep")
    assert r["info"]["config_hash"] and len(r["info"]["config_hash"]) == 12
    assert r["against"].startswith("the GPS fixes")
    # Table 6: the MA-INS on every fix after the first and thinned to one per decorrelation time
    ks = r["table6"]["mains"]
    assert ks["all"]["n"] > 140 and 0.0 <= ks["all"]["D"] <= 1.0 and 0.0 <= ks["all"]["p_ff"] <= 1.0
    assert 2 <= ks["thinned"]["n"] < ks["all"]["n"]
    assert "truth" not in r["table6"]
    # the circle manoeuvre's identification and the transitions, as the app logged them
    assert len(r["mission"]["current_ids"]) == 1
    assert any("CURRENT_ID -> RUNNING" in t for t in r["mission"]["transitions"])
    assert "circle manoeuvre done" in page


def test_a_simulated_run_with_truth_gets_the_truth_row_and_the_errors(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "S2", "--seed", "2", "--duration-s", "90", "--nav", "mains,baseline", "--out",
                 str(tmp_path / "sim"), "--no-plot", "--json"]) == 0
    capsys.readouterr()
    r = report_json(capsys, str(tmp_path / "sim"), "--out", str(tmp_path / "rep"))
    check_page(tmp_path / "rep")
    assert r["info"]["scenario"] == "S2" and r["info"]["seed"] == 2
    assert r["against"].startswith("the truth")
    assert r["thinned_from"] == "the fixes against the truth"
    # the truth itself against the fixes: the reference row of the table
    assert r["table6"]["truth"]["all"]["n"] >= 80
    m = r["metrics"]["mains"]
    assert 0.0 < m["rms_error_m"] < 15.0 and m["samples"] > 800


def test_a_folder_without_a_log_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path)]) == 2
    assert "no run.tlog" in capsys.readouterr().err
