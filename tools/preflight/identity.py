"""Two components with one MAVLink identity on a ground-station link.

A ground station keys a vehicle by its system id (QGroundControl builds it from component 1), so two
components that send HEARTBEATs as the same (system id, component id) are mixed into one vehicle: their
heartbeats, parameters and missions. The usual case is ArduSub beside BlueOS: its default identity,
system 1 component 1, is the one this app shows the ground station (``links.gcs.sysid``, ``compid``), and
BlueOS's MAVLink router hands ArduSub's messages to the ground station's UDP 14550 as well.

The doctor listens on each ground-station link for ``IDENTITY_LISTEN_S`` (sending the app's identity's
heartbeat once a second, so that a router or a ground station learns where to send) and judges what it
heard: while the doctor runs the app is not running (its first row), so a heartbeat under the app's identity
is another component's; and one identity heard with two different (MAV_TYPE, MAV_AUTOPILOT) pairs is two
components, whoever they are. The doctor's own heartbeat, should a link echo it back, is not counted.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav2

from tools.preflight.rows import OK, WARN, Row

IDENTITY_LISTEN_S = 2.5  # two 1 Hz heartbeats of a peer that learns the link's address from the first sent
CHECK = "ground-station identity"
# the heartbeat the doctor sends under the app's identity: what the app sends (a generic-autopilot submarine),
# booting (MAV_STATE_BOOT: the app is not up); never a state the running app reports
DOCTOR_HEARTBEAT = (mav2.MAV_TYPE_SUBMARINE, mav2.MAV_AUTOPILOT_GENERIC, 0, 0, mav2.MAV_STATE_BOOT)


@dataclass(frozen=True)
class Heard:
    """One HEARTBEAT as the doctor heard it on a ground-station link."""

    link: str
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0

    @property
    def identity(self) -> tuple[int, int]:
        return self.sysid, self.compid

    @property
    def kind(self) -> tuple[int, int]:
        return self.mav_type, self.autopilot

    @property
    def is_doctors_own(self) -> bool:
        return (self.mav_type, self.autopilot, self.base_mode, self.custom_mode, self.system_status) == \
            DOCTOR_HEARTBEAT


def enum_name(enum: str, value: int) -> str:
    """``MAV_TYPE`` 12 -> ``SUBMARINE`` (the enum's prefix dropped), else the number."""
    entry = mav2.enums[enum].get(value)
    return entry.name.removeprefix(f"{enum}_") if entry is not None else f"{enum} {value}"


def kind_text(kind: tuple[int, int]) -> str:
    return f"{enum_name('MAV_TYPE', kind[0])}/{enum_name('MAV_AUTOPILOT', kind[1])}"


def identity_rows(heard: Iterable[Heard], app_identity: tuple[int, int], links: Iterable[str]) -> list[Row]:
    """One row: WARN when a component heartbeats under the app's identity, or when one identity is heard with
    two kinds (MAV_TYPE/MAV_AUTOPILOT); each with the fix named. OK lists who was heard."""
    kinds: dict[tuple[int, int], dict[tuple[int, int], set[str]]] = {}
    for h in heard:
        if h.identity == app_identity and h.is_doctors_own:
            continue
        kinds.setdefault(h.identity, {}).setdefault(h.kind, set()).add(h.link)
    sysid, compid = app_identity
    problems: list[str] = []
    fixes: list[str] = []
    taken = kinds.get(app_identity)
    if taken:
        who = ", ".join(f"{kind_text(k)} on {', '.join(sorted(ls))}" for k, ls in sorted(taken.items()))
        problems.append(f"system {sysid} component {compid}, the app's identity (links.gcs.sysid, compid), is "
                        f"already heartbeating: {who}")
        fixes.append("give the other component another system id (ArduSub: SYSID_THISMAV = 2, reboot it, and set "
                     "links.autopilot.target_sysid = 2) or give the app another (links.gcs.sysid), or remove the "
                     "MAVLink router's endpoint that sends the autopilot to the ground station (docs/vehicle.md, "
                     "Beside BlueOS)")
    for ident, by_kind in sorted(kinds.items()):
        if ident == app_identity or len(by_kind) < 2:
            continue
        problems.append(f"system {ident[0]} component {ident[1]} is two components: "
                        + " and ".join(kind_text(k) for k in sorted(by_kind)))
        fixes.append(f"give one of the components heartbeating as system {ident[0]} another system id "
                     "(SYSID_THISMAV on an ArduPilot)")
    if problems:
        return [Row(CHECK, WARN, "; ".join(problems), "; ".join(fixes))]
    heard_text = ", ".join(f"{s}/{c} {kind_text(k)}" for (s, c), by_kind in sorted(kinds.items()) for k in by_kind)
    return [Row(CHECK, OK, f"system {sysid} component {compid} is the app's alone on {', '.join(links)} "
                f"({'heard ' + heard_text if heard_text else 'no other heartbeat'} in {IDENTITY_LISTEN_S:g} s)")]
