"""The app's tlog with three ground-station links (the watcher's and two more, as the demo has two): GIVEN
``hrc-auv sitl`` in lockstep with two extra ``--gcs`` links, WHEN its run.tlog is read by pymavlink's mavutil
(MAVExplorer, mavlogdump), THEN every STATUSTEXT is there once, not once per link plus the recorder's line;
the face's telemetry once per send, on link number 0, its answers on the link asked; and ``read_tlog`` reads
every notice once."""

from __future__ import annotations

import json
import socket
import subprocess
from collections import Counter
from pathlib import Path

import pytest
from pymavlink import mavutil

from app.services.recorder import frame_key
from drivers.tlog import read_tlog
from tests.system.stack import ROOT, hrc

PLAN = Path(__file__).resolve().parents[1] / "data" / "short.plan"
pytestmark = pytest.mark.slow(s=30)  # one short lockstep run


def test_three_links_give_each_statustext_once(tmp_path: Path) -> None:
    socks = []
    try:
        for _ in range(2):  # two ground stations that listen (a send to a closed port would fail, not be sent)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        ports = [s.getsockname()[1] for s in socks]
        gcs = [a for s in socks for a in ("--gcs", f"udpout:127.0.0.1:{s.getsockname()[1]}")]
        cmd = hrc("sitl", "--speed", "max", "--seed", "1", "--mission", str(PLAN), "--param", "CID_ENABLE=0",
                  "--duration-s", "40", "--strategies", "mains", "--out", str(tmp_path), "--no-plot",
                  "--rerun", "off", "--json", *gcs)
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=240)
    finally:
        for s in socks:
            s.close()
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["stopped_by"] == "duration"
    path = tmp_path / "app" / "run.tlog"
    conn = mavutil.mavlink_connection(str(path))
    texts: Counter[str] = Counter()
    face: Counter[tuple[int, bytes]] = Counter()  # the face's (record time, frame less seq): copies at one time
    links: Counter[tuple[str, int]] = Counter()
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "STATUSTEXT":
            texts[m.text] += 1
        if m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            face[(round(m._timestamp * 1e6), frame_key(bytes(m.get_msgbuf())))] += 1
            links[(m.get_type(), m._link)] += 1
    conn.close()
    # THEN the link and arming notices, once each (they were three: the recorder's line and one per link)
    for said in ("GPS up: a good fix", "autopilot armed"):
        hits = [t for t in texts if t.startswith(said)]
        assert hits and all(texts[t] == 1 for t in hits), (said, {t: texts[t] for t in hits})
    named = sorted(t for t in texts if t.startswith("ground station "))
    assert [t.split(":", 1)[0] for t in named] == ["ground station 1", "ground station 2", "ground station 3"]
    assert all(any(t.endswith(f":{p}") for t in named) for p in ports)
    # no copies per link: a copy per link would put every message of the face three times at its record time.
    # A message twice at one record time can also come from the wall clock: the face's telemetry is paced by
    # wall time, and when the SITL is descheduled for a telemetry period (a loaded machine) the same state goes
    # out twice at one simulated time. That is rare, so the share of such messages is held small instead of
    # zero (per-link copies would make it 100 %); heartbeats on link number 0
    twice = [k for k, v in face.items() if v > 1]
    assert len(twice) <= 0.05 * len(face), (len(twice), len(face), twice[:5])
    # (1 Hz of wall time: a few in a lockstep run of 40 simulated s)
    assert links[("HEARTBEAT", 0)] >= 1 and not any(k[0] == "HEARTBEAT" and k[1] for k in links)
    c = read_tlog(path, streams=("texts", "gps"))
    notices = Counter(t for _, _, t in c.texts)
    assert notices and max(notices.values()) == 1, notices.most_common(3)
