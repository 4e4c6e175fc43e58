"""The faults that live outside the simulator (``sim/faults.py``: gcs-loss, app-kill), acted on when the SITL
says they begin, and the fault table of a run: per fault its window, what the vehicle said and did, and how
soon it had good data again."""

from __future__ import annotations

import bisect
import contextlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.runlog import mission_outcome
from drivers.tlog import TlogError, read_tlog
from tools.harness.processes import Apps


@dataclass
class FaultWatch:
    """The faults that live outside the simulator (sim/faults.py: gcs-loss, app-kill), acted on when the SITL
    says they begin, and what is measured about them on the wall clock (their windows are flown at real time)."""

    gcs_cut: bool = False
    entries: list[dict[str, Any]] = field(default_factory=list)
    _gcs: dict[str, Any] | None = None
    _gcs_back: tuple[float, int, float] | None = None  # (wall, heartbeats, position time) at the link's return
    _restart: dict[str, Any] | None = None
    _restart_wall: float = math.nan
    _restart_hb0: int = 0
    _after_up: list[tuple[int, bool]] = field(default_factory=list)  # (thruster PWM, autopilot armed)
    _last_thruster_pwm: int | None = None

    def on_fault(self, obj: dict[str, Any], client: Any, apps: Apps) -> None:
        kind, begin = obj.get("kind"), bool(obj.get("begin"))
        st = client.state
        if kind == "gcs-loss":
            if begin:
                self.gcs_cut = True
                client.send_heartbeat = False
                self._gcs = {"fault": obj.get("fault"), "t_s": obj.get("t_s"), "state_before": st.state_name}
                self.entries.append(self._gcs)
            else:
                self.gcs_cut = False
                client.send_heartbeat = True
                pos_t = st.position.time_boot_s if st.position is not None else math.nan
                self._gcs_back = (time.monotonic(), st.heartbeats, pos_t)
        elif kind == "app-kill" and begin:
            entry: dict[str, Any] = {"fault": obj.get("fault"), "t_s": obj.get("t_s"), "killed": apps.name,
                                     "state_before": st.state_name, "thruster_pwm_before": self._last_thruster_pwm}
            killed_dir = apps.run_dir
            read_at = time.monotonic()
            apps.kill()
            # the simulated time at the kill: the window runs at real time from the event (read here within a
            # poll, 0.1 s, of its emission)
            kill_t = float(obj.get("t_s", math.nan)) + (time.monotonic() - read_at)
            # the log as the kill left it: readable, and how much of the end is missing
            try:
                c = read_tlog(killed_dir / "run.tlog", streams=("imu",))
                last = c.imu[-1].t_s if c.imu else math.nan
                entry.update(tlog_readable=True, tlog_samples=len(c.imu), tlog_last_t_s=last,
                             killed_at_t_s=round(kill_t, 3), tlog_lost_s=round(max(0.0, kill_t - last), 3),
                             tlog_lost_resolution_s=0.1,  # the kill's time is known to a poll of the SITL's events
                             tlog_warnings=c.warnings[:3])
            except (OSError, TlogError) as e:
                entry.update(tlog_readable=False, tlog_error=str(e))
            client.drop_pending()  # the killed life's last words: from here every HEARTBEAT is the new life's
            entry["restarted_as"] = apps.start()
            self._restart, self._restart_wall, self._restart_hb0 = entry, time.monotonic(), st.heartbeats
            self.entries.append(entry)

    def on_client(self, client: Any) -> None:
        st = client.state
        if self._gcs_back is not None and self._gcs is not None:
            wall, hb, pos_t = self._gcs_back
            if "heartbeat_back_after_s" not in self._gcs and st.heartbeats > hb:
                self._gcs["heartbeat_back_after_s"] = round(time.monotonic() - wall, 3)
                self._gcs["state_after"] = st.state_name
            if ("telemetry_back_after_s" not in self._gcs and st.position is not None
                    and st.position.time_boot_s != pos_t):
                self._gcs["telemetry_back_after_s"] = round(time.monotonic() - wall, 3)
            if "heartbeat_back_after_s" in self._gcs and "telemetry_back_after_s" in self._gcs:
                self._gcs_back = None
        r = self._restart
        if r is not None and st.heartbeats > self._restart_hb0:
            if "up_after_s" not in r:
                r["up_after_s"] = round(time.monotonic() - self._restart_wall, 3)
                r["armed_when_up"] = st.armed
                r["state_when_up"] = st.state_name
            if st.mission_total is not None:
                r["mission_items_when_up"] = st.mission_total

    def on_progress(self, obj: dict[str, Any]) -> None:
        self._last_thruster_pwm = int(obj["pwm"]["thruster"])
        r = self._restart
        if r is not None and "up_after_s" in r:
            self._after_up.append((int(obj["pwm"]["thruster"]), bool(obj.get("armed"))))
            pwms = [p for p, _ in self._after_up]
            r["thruster_pwm_after_up"] = [min(pwms), max(pwms)]
            r["autopilot_armed_after_up"] = any(a for _, a in self._after_up)  # the last life's arming, kept
            r["autopilot_armed_at_end"] = self._after_up[-1][1]  # ... until the new life disarms it
            r["progress_lines_after_up"] = len(pwms)


def fault_results(out: Path, watch: list[dict[str, Any]]) -> dict[str, Any]:
    """What each fault did, from both sides: the SITL's log of them (and its twins' counters), what the
    watcher measured (gcs-loss, app-kill), and what the app said (its failsafes and link events) and counted."""
    res: dict[str, Any] = {"watch": watch}
    sim_summary = out / "sim" / "summary.json"
    if sim_summary.exists():
        s = json.loads(sim_summary.read_text())
        res["sim"] = s.get("faults", [])
        res["twins"] = {"mti": {k: s.get("mti", {}).get(k) for k in ("corrupted_frames", "corrupted_bytes",
                                                                      "samples_unplugged", "power_ups", "plugs")},
                        "gps": {k: s.get("gps", {}).get(k) for k in ("epochs_silenced", "corrupted_epochs",
                                                                      "corrupted_bytes")},
                        "autopilot": {"dropped_link_down": s.get("autopilot", {}).get("dropped_link_down")},
                        "answer_timeouts": s.get("answer_timeouts")}
    lives: list[tuple[str, Any]] = []  # (life, its log's contents)
    for d in sorted(out.glob("app*/")):
        app: dict[str, Any] = {}
        with contextlib.suppress(OSError, TlogError):
            c = read_tlog(d / "run.tlog", streams=("imu", "gps", "texts"))
            outcome = mission_outcome(c.texts)
            app["events"] = outcome.events
            lives.append((d.name, c))
            app["transitions"] = outcome.transitions
        if (d / "summary.json").exists():
            a = json.loads((d / "summary.json").read_text())
            app["counters"] = {k: a.get(k) for k in ("mti", "gps", "ahrs_failsafes", "autopilot_failsafes",
                                                     "state", "imu_dropped")}
        res[d.name] = app
    res["table"] = fault_table(res.get("sim", []), res["watch"], res, lives)
    return res


# after a fault's end, what the vehicle says and does this long (simulated s) is still put down to it
FAULT_AFTERMATH_S = 10.0
# what the app says is stamped with its newest sample's time, which stands still while the MTi is away: a text
# stamped this much (simulated s) before a fault's start can be the fault's
FAULT_STAMP_SLACK_S = 0.5
# the words that tie what the app says to a fault of each kind (its texts name the device or link)
FAULT_WORDS: dict[str, tuple[str, ...]] = {
    "mti-unplug": ("AHRS", "MTi"), "mti-reboot": ("AHRS", "MTi"), "mti-garbage": ("AHRS", "MTi"),
    "clock-jump": ("AHRS", "MTi", "clock", "timeline"), "gps-loss": ("GPS",), "gps-garbage": ("GPS",),
    "autopilot-link-loss": ("autopilot",), "gcs-loss": ("gcs", "ground"), "app-kill": (),
}


def fault_table(sim: list[dict[str, Any]], watch: list[dict[str, Any]], res: dict[str, Any],
                lives: list[tuple[str, Any]]) -> list[dict[str, Any]]:
    """One row per fault injected: what, when (simulated s), what the vehicle said (its STATUSTEXT warnings and
    link events) and did (its state's transitions) from the fault's start to FAULT_AFTERMATH_S after its end,
    and how long after the end it had good data again (the first AHRS sample or valid fix it logged, the
    outputs neutral, the ground station's heartbeat back, the app up again)."""
    begins = [e for e in sim if e.get("begin")]
    ends = {e["fault"]: e for e in sim if not e.get("begin")}
    watched = {str(e.get("fault")): e for e in watch}
    said: list[tuple[float, str, str]] = []  # (t_s, life, text)
    did: list[tuple[float, str, str]] = []
    for life, c in lives:
        o = mission_outcome(c.texts)
        said += [(float(e["t_s"]), life, str(e["text"])) for e in o.events]
        did += [(float(t["t_s"]), life, f"{t['from']} -> {t['to']}: {t['reason']}") for t in o.transitions]
    rows = []
    for b in begins:
        text, kind, t0 = str(b["fault"]), str(b["kind"]), float(b["t_s"])
        end = ends.get(text)
        t1 = float(end["t_s"]) if end is not None else None
        until = (t1 if t1 is not None else math.inf) + FAULT_AFTERMATH_S

        words = FAULT_WORDS.get(kind, ())

        def within(items: list[tuple[float, str, str]], lo: float = t0 - FAULT_STAMP_SLACK_S, hi: float = until,
                   words: tuple[str, ...] = words, kind: str = kind) -> list[str]:
            # an app-kill's are the new life's words; the others' those naming their device or link
            return [f"t={t:.1f} {'' if life == 'app' else life + ': '}{x}" for t, life, x in sorted(items)
                    if lo <= t <= hi and (life != "app" if kind == "app-kill" else
                                          not words or any(w.lower() in x.lower() for w in words))]

        row: dict[str, Any] = {"fault": text, "kind": kind, "begin_t_s": t0, "end_t_s": t1,
                               "said": within(said), "did": within(did, words=())}
        row["recovered"] = _recovery(kind, b, end, watched.get(text), res, lives, t1)
        rows.append(row)
    return rows


def _first_after(ts: list[float], t: float) -> float | None:
    i = bisect.bisect_right(ts, t)
    return ts[i] if i < len(ts) else None


def _recovery(kind: str, begin: dict[str, Any], end: dict[str, Any] | None, watched: dict[str, Any] | None,
              res: dict[str, Any], lives: list[tuple[str, Any]], t_end: float | None) -> str:
    """How long after the fault's end the vehicle had good data again, in words, from what was measured."""
    c = lives[0][1] if lives else None
    if kind in ("mti-unplug", "mti-reboot"):
        at = t_end if kind == "mti-unplug" else float(begin["t_s"])
        if at is None:
            return "never (for good)"
        m = (end if kind == "mti-unplug" else begin) or {}
        first = _first_after([s.t_s for s in c.imu], at) if c is not None else None
        parts = []
        if "app_reconfigured_after_s" in m:
            parts.append(f"MTi configured again {m['app_reconfigured_after_s']:.2f} s (wall) after")
        if first is not None:
            parts.append(f"first AHRS sample {first - at:.2f} s after")
        return "; ".join(parts) or "no AHRS sample since"
    if kind == "gps-loss":
        if t_end is None:
            return "never (for good)"
        first = _first_after([f.t_s for f in c.gps if f.valid], t_end) if c is not None else None
        return f"first valid fix {first - t_end:.2f} s after the end" if first is not None else "no valid fix since"
    if kind == "autopilot-link-loss":
        n = begin.get("thruster_neutral_after_s")
        txt = f"thruster at trim {n:.2f} s after the cut" if n is not None else "thruster never at trim"
        return txt + ("" if t_end is not None else "; link cut for good")
    if kind == "gcs-loss" and watched is not None:
        hb = watched.get("heartbeat_back_after_s")
        return f"heartbeat back {hb:.2f} s (wall) after the end" if hb is not None else "heartbeat not back"
    if kind == "app-kill" and watched is not None:
        up = watched.get("up_after_s")
        return (f"{watched.get('restarted_as')} up {up:.2f} s (wall) after the kill, {watched.get('state_when_up')}"
                if up is not None else "not up again")
    if kind in ("mti-garbage", "gps-garbage"):
        tw = res.get("twins", {}).get("mti" if kind == "mti-garbage" else "gps", {})
        n = tw.get("corrupted_frames" if kind == "mti-garbage" else "corrupted_epochs")
        return f"no outage: {n} corrupted {'frames' if kind == 'mti-garbage' else 'epochs'}, skipped"
    if kind == "clock-jump":
        tl = ((res.get("app") or {}).get("counters") or {}).get("mti", {}) or {}
        t = tl.get("timeline") or {}
        return f"timeline mended (jumps {t.get('jumps')}, wraps {t.get('wraps')}, backward {t.get('backward_jumps')})"
    return "-"


def faults_text(table: list[dict[str, Any]]) -> str:
    """The fault table for a terminal: per fault its window, then what the vehicle said and did, and how it
    recovered."""
    lines = []
    for r in table:
        end = ("for good" if r["end_t_s"] is None else "(at once)" if r["end_t_s"] == r["begin_t_s"]
               else f"until t={r['end_t_s']:.1f} s")
        lines.append(f"  {r['fault']}: t={r['begin_t_s']:.1f} s {end}")
        for label, items in (("said", r["said"]), ("did", r["did"])):
            shown = items[:6] + ([f"... {len(items) - 6} more"] if len(items) > 6 else [])
            lines.append(f"    {label:<9} " + ("nothing" if not shown else shown[0]))
            lines += [f"    {'':<9} {x}" for x in shown[1:]]
        lines.append(f"    {'recovered':<9} {r['recovered']}")
    return "\n".join(lines)
