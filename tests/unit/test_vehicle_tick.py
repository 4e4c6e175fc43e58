"""The vehicle tick's contract: where fixes and depths go, when navigation starts, what events do."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.config import Config, replace
from app.mission import MissionResult, MissionState
from app.mission_files import waypoint
from app.vehicle import (
    Abort,
    Arm,
    ClearMission,
    Disarm,
    Failsafe,
    FailsafeAction,
    Outcome,
    SetParams,
    Severity,
    StartMission,
    UploadMission,
    VehicleTick,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import DepthSample, GpsFix, ImuSample

DT = 0.01


def imu(t: float, heading: float = 0.3) -> ImuSample:
    return ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=heading,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))


def fix(t: float, origin: Origin, north: float = 10.0, east: float = -5.0, quality: int = 1) -> GpsFix:
    lat, lon = origin.to_geodetic(north, east)
    return GpsFix(t_s=t, lat_deg=lat, lon_deg=lon, fix_quality=quality)


@pytest.fixture
def tick(cfg: Config) -> VehicleTick:
    return VehicleTick(replace(cfg, {"mission": {"current_id_enable": False}}), strategies=("mains", "baseline"))


def plan(origin: Origin) -> tuple:
    pts = [(0.0, 0.0), (400.0, 0.0), (400.0, 400.0)]
    return tuple(waypoint(i, *origin.to_geodetic(n, e)) for i, (n, e) in enumerate(pts))


def test_fixes_go_with_the_first_sample_at_or_after_their_time(tick: VehicleTick) -> None:
    o = tick.origin
    out = tick.step(imu(1.00), gps=[fix(1.005, o)])  # a fix from between samples: held
    assert out.gps is None and not tick.initialised
    out = tick.step(imu(1.01))
    assert out.gps is not None and out.gps.t_s == 1.005  # the first sample at or after it
    assert tick.initialised and set(out.nav) == {"mains", "baseline"}
    assert out.nav["mains"].north_m == pytest.approx(10.0, abs=1e-6)
    # two fixes on one sample: the newest is used, the other counted as superseded
    out = tick.step(imu(1.02), gps=[fix(1.015, o, 11.0), fix(1.019, o, 12.0)])
    assert out.gps is not None and out.gps.t_s == 1.019 and tick.counters.gps_superseded == 1
    # a fix arriving after its sample was processed goes with the next one, counted as late
    out = tick.step(imu(1.03), gps=[fix(1.00, o)])
    assert out.gps is not None and tick.counters.gps_late >= 1
    # no fix (quality 0): not used, counted
    out = tick.step(imu(1.04), gps=[fix(1.04, o, quality=0)])
    assert out.gps is None and tick.counters.gps_invalid == 1


def test_depth_is_the_newest_reading_placed_at_or_before_the_sample(tick: VehicleTick) -> None:
    tick.step(imu(0.0), depth=[DepthSample(0.0, 1.0), DepthSample(0.05, 2.0)])
    assert tick.depth_m == 1.0  # the later one waits for its sample
    tick.step(imu(0.05))
    assert tick.depth_m == 2.0
    out = tick.step(imu(0.06), depth=[DepthSample(0.055, 2.5), DepthSample(0.06, 2.6)])
    assert out.depth_m == 2.6


def test_a_mission_starts_only_once_navigation_has_a_position(tick: VehicleTick) -> None:
    o = tick.origin
    assert tick.apply(UploadMission(plan(o))).accepted
    assert tick.apply(Arm()).accepted
    r = tick.apply(StartMission())
    assert r.outcome == Outcome.TEMPORARILY_REJECTED and "no GPS fix" in r.text
    tick.step(imu(0.0), gps=[fix(0.0, o)])
    assert tick.apply(StartMission()).accepted
    out = tick.step(imu(DT))
    assert out.mission is not None and out.mission.state == MissionState.RUNNING
    assert out.command.thruster_on


def test_a_depth_beyond_depth_max_aborts_and_says_why(tick: VehicleTick) -> None:
    """The depth the autopilot reports, placed on a sample, beyond guidance.max_depth_m (DEPTH_MAX_M) by more
    than the 0.5 m margin: ABORT on that sample, its transition naming the depth and the key; thruster off."""
    o = tick.origin
    tick.step(imu(0.0), gps=[fix(0.0, o)])
    tick.apply(UploadMission(plan(o)))
    assert tick.apply(Arm()).accepted and tick.apply(StartMission()).accepted
    limit = tick.cfg.guidance.max_depth_m
    out = tick.step(imu(DT), depth=[DepthSample(DT, limit + 0.4)])  # within the margin: flies on
    assert out.mission is not None and out.mission.state == MissionState.RUNNING
    out = tick.step(imu(2 * DT), depth=[DepthSample(2 * DT, limit + 0.6)])
    assert out.mission is not None and out.mission.state == MissionState.ABORT
    (tr,) = out.mission.transitions
    assert "beyond guidance.max_depth_m" in tr.reason and f"{limit + 0.6:.2f} m" in tr.reason
    assert not tick.step(imu(3 * DT)).command.thruster_on


def test_arm_and_start_are_idempotent_disarm_is_refused_while_flying(tick: VehicleTick) -> None:
    o = tick.origin
    tick.step(imu(0.0), gps=[fix(0.0, o)])
    tick.apply(UploadMission(plan(o)))
    assert tick.apply(Arm()).accepted and tick.apply(Arm()).accepted  # MAVSDK resends after 0.5 s
    assert tick.apply(StartMission()).accepted and tick.apply(StartMission()).accepted
    assert tick.apply(StartMission(first_seq=2)).outcome == Outcome.DENIED
    assert tick.apply(Disarm()).outcome == Outcome.DENIED
    assert tick.apply(Abort("test")).accepted and tick.state == MissionState.ABORT
    assert tick.apply(Disarm()).accepted and tick.state == MissionState.IDLE
    assert tick.apply(Disarm()).accepted  # already disarmed: still an answer, not an error


def test_a_refused_mission_keeps_the_one_held_and_names_the_code(tick: VehicleTick) -> None:
    o = tick.origin
    good = plan(o)
    assert tick.apply(UploadMission(good)).accepted
    bad = (*good[:2], waypoint(2, 91.0, o.lon_deg))
    r = tick.apply(UploadMission(bad))
    assert not r.accepted and r.mission_result == MissionResult.INVALID_PARAM5_X and "item 2" in r.text
    assert tick.mission_items[2].lat_deg == good[2].lat_deg
    assert tick.apply(ClearMission()).accepted and tick.mission_items == ()


def test_parameters_change_the_loops_in_flight_and_bad_values_are_refused(tick: VehicleTick) -> None:
    assert tick.apply(SetParams({"control": {"heading": {"kp": 1.5}}})).accepted
    assert tick.pilot is not None and tick.pilot.autopilot.heading_pid.cfg.kp == 1.5
    assert tick.apply(SetParams({"guidance": {"heading_rate_limit_degps": 2.0}})).accepted
    assert tick.pilot.mission.heading_ref.rate_radps == pytest.approx(math.radians(2.0))
    r = tick.apply(SetParams({"guidance": {"heading_rate_limit_degps": 9.0}}))
    assert r.outcome == Outcome.DENIED and "heading_rate_limit_degps" in r.text and "4.0" in r.text
    assert tick.pilot.mission.heading_ref.rate_radps == pytest.approx(math.radians(2.0))  # unchanged


@pytest.mark.parametrize(("action", "state"), [(FailsafeAction.ABORT, MissionState.ABORT),
                                               (FailsafeAction.SURFACE, MissionState.COMPLETE),
                                               (FailsafeAction.CONTINUE, MissionState.RUNNING)])
def test_failsafe_actions(tick: VehicleTick, action: FailsafeAction, state: MissionState) -> None:
    o = tick.origin
    tick.step(imu(0.0), gps=[fix(0.0, o)])
    tick.apply(UploadMission(plan(o)))
    tick.apply(Arm())
    tick.apply(StartMission())
    tick.step(imu(DT))
    tick.apply(Failsafe("gcs", "no heartbeat for 5 s", action))
    assert tick.state == state
    if action == FailsafeAction.CONTINUE:
        assert any("carrying on" in n.text for n in tick.take_notices())


def test_outcome_and_severity_are_mavlinks_numbers() -> None:
    for o in Outcome:
        assert getattr(mav2, f"MAV_RESULT_{o.name}") == o.value
    for s in Severity:
        assert getattr(mav2, f"MAV_SEVERITY_{s.name}") == s.value
