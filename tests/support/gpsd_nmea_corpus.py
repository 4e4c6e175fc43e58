"""Build tests/data/nmea-gpsd-corpus from a gpsd git repository: the NMEA captures of gpsd's regression
suite (``test/daemon/*.log``) and, from each capture's ``.log.chk``, gpsd's fixes as ``expected.json``.

    python -m tests.support.gpsd_nmea_corpus --gpsd-git /path/to/gpsd.git [--ref release-3.20]

The git directory may be bare; files are read with ``git show``, nothing is checked out.

Which captures: those with a ``.chk``, at least one GGA or RMC sentence, and at least 90 % of their
non-comment bytes in ``$``/``!`` lines. The last rule leaves out captures of binary protocols (SiRF,
UBX...) that only mix in a few NMEA sentences; at release 3.20 it drops one (a u-blox ZED-F9P log that
is mostly UBX) and keeps 89. The captures are copied byte for byte (their ``#`` header names the
receiver and the licence).

What a ``.chk`` holds: the sentences gpsd accepted, in capture order, each followed by the JSON reports
it triggered. gpsd reports while a receiver's cycle builds up, so one epoch has several TPV reports;
the last one is gpsd's final word on it. A TPV names its epoch by ``time``, but gpsd leaves ``time``
out until it knows the date (never, for some receivers); such a TPV belongs to the epoch of the latest
sentence in the ``.chk`` that carries a time of day (GGA, RMC or GLL, read from the sentence text, so
this does not depend on the parser under test). One field comes from elsewhere: gpsd replaces GGA's
altitude by Garmin's proprietary ``$PGRMZ`` (in feet, rounded) when it follows, so the altitude is
that of the epoch's last 3D TPV not triggered by ``$PGRMZ``.

expected.json, per capture:
- ``fixes``: ``[t, lat, lon, alt, mode]`` for each epoch whose final TPV has mode 2 or 3 and a
  position; ``t`` is UTC seconds of the day (ms resolution; null if gpsd reported before any
  sentence with a time), ``alt`` the MSL altitude in metres (null unless mode 3);
- ``nofix``: the epochs whose final TPV has mode 0 or 1 (gpsd said "no fix").
Dates are not kept: gpsd's regression dates are skewed by its GPS-week-rollover handling.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
from pathlib import Path

NMEA_SHARE = 0.9
_FIX_SENTENCE = re.compile(rb"^\$..(GGA|RMC),", re.MULTILINE)
_HHMMSS = re.compile(r"^(\d\d)(\d\d)(\d\d(?:\.\d+)?)$")
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "data" / "nmea-gpsd-corpus"


def _git(gitdir: Path, *args: str) -> bytes:
    return subprocess.run(["git", "-C", str(gitdir), *args], check=True, capture_output=True).stdout


def is_nmea_capture(log: bytes) -> bool:
    """GGA or RMC present, and the capture is NMEA rather than a binary protocol with some NMEA."""
    if not _FIX_SENTENCE.search(log):
        return False
    body = [ln.rstrip(b"\r") for ln in log.split(b"\n")]
    body = [ln for ln in body if ln and not ln.startswith(b"#")]
    total = sum(len(ln) + 1 for ln in body)
    nmea = sum(len(ln) + 1 for ln in body if ln[:1] in (b"$", b"!"))
    return total > 0 and nmea / total >= NMEA_SHARE


def sentence_time(line: str) -> float | None:
    """UTC seconds of the day printed in a GGA, RMC or GLL sentence (``hhmmss[.sss]``), else None."""
    fields = line.split("*", 1)[0].split(",")
    kind = fields[0][3:]
    idx = {"GGA": 1, "RMC": 1, "GLL": 5}.get(kind)
    if idx is None or len(fields) <= idx:
        return None
    m = _HHMMSS.match(fields[idx])
    if m is None:
        return None
    hh, mm, ss = int(m[1]), int(m[2]), float(m[3])
    if hh > 23 or mm > 59 or ss >= 61.0:
        return None
    return round(hh * 3600 + mm * 60 + ss, 3)


def _tod(iso: str) -> float:
    """``2019-04-12T00:39:56.000Z`` -> seconds of the day."""
    hh, mm, ss = iso[11:].rstrip("Z").split(":")
    return round(int(hh) * 3600 + int(mm) * 60 + float(ss), 3)


def expected_fixes(chk: str) -> dict[str, list]:
    """gpsd's final word on each epoch of one ``.chk`` (see the module docstring)."""
    final: dict[float | None, dict] = {}
    alt: dict[float | None, float] = {}
    order: list[float | None] = []
    current: float | None = None
    trigger = ""
    for line in chk.splitlines():
        if line.startswith("$"):
            trigger = line[1:6]
            t = sentence_time(line)
            if t is not None:
                current = t
            continue
        if not line.startswith("{"):
            continue
        report = json.loads(line)
        if report.get("class") != "TPV":
            continue
        key = _tod(report["time"]) if "time" in report else current
        if key not in final:
            order.append(key)
        final[key] = report
        a = report.get("altMSL", report.get("alt"))
        if report.get("mode") == 3 and a is not None and trigger != "PGRMZ":
            alt[key] = a
    fixes, nofix = [], []
    for key in order:
        r = final[key]
        if r.get("mode", 0) >= 2 and "lat" in r and "lon" in r:
            fixes.append([key, r["lat"], r["lon"], alt.get(key) if r["mode"] == 3 else None, r["mode"]])
        else:
            nofix.append(key)
    return {"fixes": fixes, "nofix": nofix}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gpsd-git", type=Path, required=True, help="a clone (bare or not) of gpsd")
    ap.add_argument("--ref", default="release-3.20", help="tag or commit to read (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args()
    commit = _git(args.gpsd_git, "rev-parse", f"{args.ref}^{{commit}}").decode().strip()
    names = _git(args.gpsd_git, "ls-tree", "--name-only", commit, "test/daemon/").decode().split()
    args.out.mkdir(parents=True, exist_ok=True)
    captures: dict[str, dict] = {}
    for path in sorted(names):
        if not path.endswith(".log") or f"{path}.chk" not in names:
            continue
        log = _git(args.gpsd_git, "show", f"{commit}:{path}")
        if not is_nmea_capture(log):
            continue
        name = path.rsplit("/", 1)[1]
        (args.out / name).write_bytes(log)
        chk = _git(args.gpsd_git, "show", f"{commit}:{path}.chk").decode("latin-1")
        captures[name] = expected_fixes(chk)
    (args.out / "COPYING").write_bytes(_git(args.gpsd_git, "show", f"{commit}:COPYING"))
    doc = {"source": {"project": "gpsd", "ref": args.ref, "commit": commit, "path": "test/daemon"},
           "captures": captures}
    text = json.dumps(doc, indent=0, separators=(",", ":"))
    # one fix per line: small enough to diff, without indenting every number
    text = re.sub(r"\[\n([^\[\]]*?)\n\]", lambda m: "[" + m[1].replace("\n", "") + "]", text)
    (args.out / "expected.json").write_text(text + "\n", encoding="utf-8")
    print(f"{len(captures)} captures from gpsd {args.ref} ({commit[:12]}) into {args.out}")


if __name__ == "__main__":
    main()
