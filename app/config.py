"""Configuration schema and loading: every parameter declared once, with default, bounds, unit, meaning.

Values live in TOML (``config/hrc_auv.toml`` for the vehicle, with provenance comments beside each
number; profiles such as ``config/profiles/sitl.toml`` layer over it). Loading validates with pydantic;
a bad value is refused with its key, its value and the allowed range, and an unknown key is an error.

Each section below is owned by the subsystem that reads it; ``sim/`` and ``app/nav/`` both read
``vehicle`` so the NLDM and the VDNM are derived from the same numbers. The drivers' link settings are
declared below the drivers (``drivers/vocab/link_settings.py``, with the ``P`` and ``Section`` of
``drivers/vocab/schema.py``) and composed here under ``links``, so a driver takes its own section and
needs nothing of the app.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError

from drivers.vocab.link_settings import AutopilotLinkConfig, GpsLinkConfig, MtiLinkConfig
from drivers.vocab.schema import P, Section

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_VEHICLE_FILE = CONFIG_DIR / "hrc_auv.toml"


# --------------------------------------------------------------------------------------------------
# Vehicle: geometry, mass, hydrodynamics, propeller, fins, actuators (config/hrc_auv.toml says where each comes from)
# --------------------------------------------------------------------------------------------------


class HullConfig(Section):
    length_m: float = P(3.6, "m", "hull length overall", gt=0.3, le=20.0)
    diameter_m: float = P(0.5, "m", "maximum hull diameter", gt=0.05, le=3.0)
    water_density_kgpm3: float = P(1025.0, "kg/m^3", "sea water density", ge=990.0, le=1050.0)
    gravity_mps2: float = P(9.81, "m/s^2", "gravitational acceleration", ge=9.7, le=9.9)
    buoyancy_over_weight: float = P(1.0, "-", "B/W; 1 is neutral (ballasted neutral)", ge=0.9, le=1.1)
    z_g_m: float = P(0.05, "m", "centre of gravity below the centre of buoyancy (origin)", ge=0.0, le=0.5)
    x_g_m: float = P(0.0, "m", "centre of gravity ahead of the centre of buoyancy", ge=-0.5, le=0.5)
    inertia_scale_roll: float = P(1.0, "-", "Ixx relative to a solid spheroid of the same mass", gt=0.1, le=5.0)
    inertia_scale_pitch_yaw: float = P(1.0, "-", "Iyy=Izz relative to a solid spheroid", gt=0.1, le=5.0)


class DampingConfig(Section):
    axial_drag_coefficient: float = P(0.362, "-", "surge drag coefficient on the frontal area", gt=0.0, le=2.0)
    crossflow_drag_coefficient: float = P(1.1, "-", "cross-flow Cd of the hull's strips (Hoerner)", gt=0.0, le=3.0)
    body_lift_coefficient: float = P(1.2, "-", "hull lift slope c_y_beta on d^2 (Prestero)", ge=0.0, le=5.0)
    body_lift_centre_over_length: float = P(-0.24, "-", "hull lift centre x_cp / L (Prestero)", ge=-0.5, le=0.5)
    surge_time_constant_s: float = P(20.0, "s", "linear surge damping time constant (Fossen)", gt=0.5, le=1000.0)
    sway_time_constant_s: float = P(20.0, "s", "linear sway/heave damping time constant", gt=0.5, le=1000.0)
    yaw_time_constant_s: float = P(5.0, "s", "linear yaw/pitch damping time constant", gt=0.1, le=1000.0)
    roll_damping_ratio: float = P(0.3, "-", "roll damping ratio (Fossen)", gt=0.0, le=2.0)


class PropellerConfig(Section):
    diameter_m: float = P(0.35, "m", "propeller diameter", gt=0.02, le=2.0)
    kt0: float = P(0.45, "-", "thrust coefficient at J=0 (Wageningen B-series fit)", gt=0.0, le=1.0)
    kt_slope: float = P(0.45, "-", "dKT/dJ (KT = kt0 - kt_slope J)", ge=0.0, le=2.0)
    wake_fraction: float = P(0.1, "-", "Va = (1 - w) u_r", ge=0.0, le=0.5)
    thrust_deduction: float = P(0.1, "-", "net thrust = (1 - t) T", ge=0.0, le=0.5)
    rpm_24v: float = P(500.0, "rpm", "free-running shaft speed on the 24 V battery", gt=0.0, le=5000.0)
    rpm_48v: float = P(718.0, "rpm", "free-running shaft speed on the 48 V battery", gt=0.0, le=5000.0)
    rpm_max: float = P(900.0, "rpm", "shaft speed limit of the motor", gt=0.0, le=5000.0)
    time_constant_s: float = P(1.0, "s", "first-order shaft speed response", gt=0.01, le=20.0)


class FinConfig(Section):
    area_m2: float = P(0.03, "m^2", "planform area of one movable control surface", gt=0.0, le=2.0)
    fixed_area_m2: float = P(0.125, "m^2", "planform area of one fixed stabiliser fin ahead of it", ge=0.0, le=5.0)
    lift_slope_per_rad: float = P(3.0, "1/rad", "fin lift curve slope CL_alpha", gt=0.0, le=7.0)
    x_over_length: float = P(-0.47, "-", "fin centre of pressure x / L (stern)", ge=-0.55, le=0.0)
    max_deflection_rad: float = P(0.5236, "rad", "mechanical deflection limit (+-30 deg)", gt=0.0, le=0.8)
    max_rate_radps: float = P(0.5236, "rad/s", "servo rate limit", gt=0.0, le=10.0)
    time_constant_s: float = P(0.1, "s", "first-order servo response", gt=0.001, le=5.0)


class VehicleConfig(Section):
    name: str = "HRC-AUV"
    hull: HullConfig = HullConfig()
    damping: DampingConfig = DampingConfig()
    propeller: PropellerConfig = PropellerConfig()
    fins: FinConfig = FinConfig()


# --------------------------------------------------------------------------------------------------
# Environment: current and waves (docs/mathematics.md, 'Environment and sensors')
# --------------------------------------------------------------------------------------------------


class CurrentConfig(Section):
    speed_mps: float = P(0.2, "m/s", "mean current speed", ge=0.0, le=2.0)
    direction_deg: float = P(100.0, "deg", "where the water flows to, clockwise from north", ge=-360.0, le=360.0)
    gauss_markov_mu_per_s: float = P(1.0 / 600.0, "1/s", "speed Gauss-Markov inverse time constant",
                                     ge=0.0, le=1.0)
    gauss_markov_sigma_mps: float = P(0.005, "m/s", "stationary std of the speed about its mean", ge=0.0, le=0.5)
    max_speed_mps: float = P(0.3, "m/s", "clip of the current speed (design limit)", ge=0.0, le=2.0)
    direction_drift_degps: float = P(0.0, "deg/s", "slow change of direction (0: constant)", ge=-1.0, le=1.0)


class WaveConfig(Section):
    sea_state: int = P(2, "-", "Douglas sea state 0-4", ge=0, le=4)
    omega0_radps: float = P(6.0, "rad/s", "wave fundamental frequency (paper)", gt=0.0, le=20.0)
    damping_lambda: float = P(0.1, "-", "relative damping of the wave model", gt=0.0, le=1.0)
    # per-sea-state stationary std of each channel's output xh2 (index = sea state); K_w follows from it
    heading_std_by_sea_state_rad: tuple[float, float, float, float, float] = (0.0, 0.001, 0.003, 0.006, 0.01)
    sway_std_by_sea_state_mps: tuple[float, float, float, float, float] = (0.0, 0.005, 0.015, 0.03, 0.05)
    heave_std_by_sea_state_mps: tuple[float, float, float, float, float] = (0.0, 0.005, 0.02, 0.04, 0.06)


class EnvironmentConfig(Section):
    current: CurrentConfig = CurrentConfig()
    waves: WaveConfig = WaveConfig()


# --------------------------------------------------------------------------------------------------
# Sensors: error models of the AHRS, GPS and depth (docs/mathematics.md, 'Environment and sensors')
# --------------------------------------------------------------------------------------------------


class AhrsConfig(Section):
    rate_hz: float = P(100.0, "Hz", "output rate", gt=1.0, le=1000.0)
    gyro_noise_degps_rthz: float = P(0.03, "deg/s/sqrt(Hz)", "gyro white noise density", ge=0.0, le=1.0)
    gyro_bias_instability_degph: float = P(18.0, "deg/h", "gyro in-run bias (Gauss-Markov std)", ge=0.0, le=500.0)
    gyro_bias_time_s: float = P(300.0, "s", "gyro bias correlation time", gt=1.0, le=1e5)
    accel_noise_ug_rthz: float = P(60.0, "ug/sqrt(Hz)", "accelerometer white noise density", ge=0.0, le=1e4)
    accel_bias_instability_ug: float = P(15.0, "ug", "accelerometer in-run bias std", ge=0.0, le=1e4)
    accel_bias_time_s: float = P(300.0, "s", "accelerometer bias correlation time", gt=1.0, le=1e5)
    accel_turn_on_bias_mg: float = P(3.0, "mg", "turn-on bias std per axis", ge=0.0, le=100.0)
    roll_pitch_error_deg: float = P(0.2, "deg", "roll/pitch error RMS", ge=0.0, le=10.0)
    roll_pitch_error_time_s: float = P(60.0, "s", "roll/pitch error Gauss-Markov correlation time", gt=0.1,
                                       le=1e5)
    heading_deviation_rms_deg: float = P(1.0, "deg", "RMS over headings of the deviation curve", ge=0.0, le=20.0)
    deviation_seed: int = P(-1, "-", "the vehicle's deviation curve: -1 drawn per run from the run's seed; "
                            "0 or more: one vehicle, the same curve in every run (calibrate on one run, fly "
                            "another)", ge=-1, le=2**31 - 1)
    heading_gm_rms_deg: float = P(0.3, "deg", "heading Gauss-Markov error RMS", ge=0.0, le=10.0)
    heading_gm_time_s: float = P(300.0, "s", "heading Gauss-Markov correlation time", gt=1.0, le=1e5)
    heading_white_deg: float = P(0.1, "deg", "heading white noise std", ge=0.0, le=10.0)
    mag_declination_deg: float = P(0.0, "deg", "magnetic declination (simulated field)", ge=-180.0, le=180.0)
    mag_inclination_deg: float = P(50.0, "deg", "magnetic inclination (simulated field)", ge=-90.0, le=90.0)


class GpsConfig(Section):
    rate_hz: float = P(1.0, "Hz", "fix rate", gt=0.01, le=50.0)
    horizontal_variance_m2: float = P(5.26, "m^2", "per-axis variance (paper: Garmin XL-12)", ge=0.0, le=1e4)
    correlated_fraction: float = P(0.8, "-", "share of the variance that is time-correlated", ge=0.0, le=1.0)
    correlation_time_s: float = P(60.0, "s", "Gauss-Markov correlation time of the error", gt=0.1, le=1e5)
    max_fix_depth_m: float = P(0.3, "m", "no fix below this depth (antenna under water)", ge=0.0, le=5.0)
    origin_lat_deg: float = P(23.15, "deg", "mission origin latitude (Havana bay area)", ge=-90.0, le=90.0)
    origin_lon_deg: float = P(-82.36, "deg", "mission origin longitude", ge=-180.0, le=180.0)
    num_sats: int = P(8, "-", "satellites reported in GGA", ge=0, le=40)
    hdop: float = P(1.2, "-", "HDOP reported in GGA", ge=0.0, le=99.0)
    velocity_noise_mps: float = P(0.05, "m/s", "white noise std per axis on the ground velocity (speed, course)",
                                  ge=0.0, le=10.0)
    utc_start_s: float = P(36000.0, "s", "simulated receiver's UTC time of day at t_s = 0", ge=0.0, lt=86400.0)


class DepthSensorConfig(Section):
    rate_hz: float = P(10.0, "Hz", "depth sample rate", gt=0.1, le=200.0)
    noise_m: float = P(0.02, "m", "white noise std", ge=0.0, le=1.0)


class SensorsConfig(Section):
    ahrs: AhrsConfig = AhrsConfig()
    gps: GpsConfig = GpsConfig()
    depth: DepthSensorConfig = DepthSensorConfig()


# --------------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------------


class SimConfig(Section):
    dt_s: float = P(0.01, "s", "plant integration step (RK4) = the AHRS period", gt=1e-4, le=0.1)
    seed: int = P(1, "-", "seed of the one random generator of a run", ge=0, le=2**63 - 1)


# --------------------------------------------------------------------------------------------------
# Navigation (VDNM, INS, MA-INS, baseline; docs/mathematics.md): owned by app/nav
# --------------------------------------------------------------------------------------------------


class CurrentIdConfig(Section):
    """Sea-current identification from the circle manoeuvre (the paper's procedure, app/nav/current_id.py)."""

    spacing_s: float = P(15.0, "s", "time between the three points of a triplet (paper: 10-20 s)",
                         gt=0.1, le=600.0)
    centre_step_s: float = P(1.0, "s", "time between the first points of successive triplets", gt=0.0, le=600.0)
    min_shape: float = P(0.1, "-", "near-collinear rejection: smallest 4 sqrt(3) area / (a^2 + b^2 + c^2) of "
                         "a triplet's triangle (1 equilateral, 0 collinear)", ge=0.0, lt=1.0)
    min_centres: int = P(10, "-", "fewest valid circumcentres to fit", ge=3, le=100000)
    min_turns: float = P(1.0, "turn", "least total turn of the track for it to count as a turning path",
                         ge=0.0, le=1000.0)
    huber_k: float = P(2.45, "-", "Huber threshold on the 2D centre residual / sigma (2.45: 95 % of the "
                       "Rayleigh law)", gt=0.1, le=100.0)
    drift_iterations: int = P(10, "-", "re-fits of the centres of the drift-corrected positions "
                              "(0: regress the raw centres)", ge=0, le=100)
    settle_s: float = P(20.0, "s", "time skipped at the start of the circle manoeuvre, while the turn settles",
                        ge=0.0, le=600.0)


class HeadingCalConfig(Section):
    """The AHRS deviation curve learnt from the circle manoeuvre (app/nav/heading_cal.py)."""

    learn: bool = Field(True, description="fit B, C, D, E (compass against gyro) when the circle manoeuvre "
                        "ends, and correct the AHRS heading with them from then on")
    slow_knot_s: float = P(120.0, "s", "knot spacing of the spline that takes the compass's slow errors "
                           "(longer than a turn, shorter than the 300 s Gauss-Markov time)", ge=30.0, le=3600.0)
    hac_lag_bins: int = P(30, "bins", "Newey-West lag of the standard errors (1 s bins)", ge=0, le=3600)
    min_turns: float = P(1.5, "turn", "least total turn to fit the curve from", ge=1.0, le=1000.0)
    max_se_deg: float = P(0.2, "deg", "a fit is used only when every term's standard error is below this",
                          gt=0.0, le=5.0)
    learn_offset: bool = Field(True, description="fit A (the constant) from the straight legs a mission flies at "
                               "the surface (GPS velocity against the heading) when it ends, for the next runs")
    leg_max_rate_degps: float = P(0.3, "deg/s", "a straight leg turns slower than this", gt=0.0, le=10.0)
    leg_min_s: float = P(60.0, "s", "shortest straight leg used (its first third dropped: the settling)",
                         ge=10.0, le=3600.0)
    offset_prior_std_deg: float = P(0.41, "deg", "std of the heading offset A before any straight leg (the compass's "
                                    "mounting): a transit's one-heading fit is combined with it (A shrunk towards 0 "
                                    "by prior^2 / (prior^2 + se^2)), so a leg whose current is poorly known corrects "
                                    "less", gt=0.0, le=20.0)


class MainsNoiseConfig(Section):
    """MA-INS noise: continuous process-noise densities of the VDNM, diagonal R, initial std (docs/mathematics.md)."""

    q_u_mps2_rthz: float = P(0.01, "m/s^2/sqrt(Hz)", "surge model-error acceleration density", gt=0.0, le=10.0)
    q_v_mps2_rthz: float = P(0.01, "m/s^2/sqrt(Hz)", "sway model-error acceleration density", gt=0.0, le=10.0)
    q_r_radps2_rthz: float = P(0.001, "rad/s^2/sqrt(Hz)", "yaw model-error acceleration density",
                               gt=0.0, le=1.0)
    q_pos_mps_rthz: float = P(0.05, "m/s/sqrt(Hz)", "position (linearised kinematics) error density",
                              gt=0.0, le=10.0)
    q_psi_radps_rthz: float = P(0.0005, "rad/s/sqrt(Hz)", "heading (linearised kinematics) error density",
                                gt=0.0, le=1.0)
    q_vc_mps_rthz: float = P(0.0003, "m/s/sqrt(s)", "current-speed driving noise density (random walk "
                             "when nav.current_mu_per_s is 0)", gt=0.0, le=1.0)
    r_u_ins_mps: float = P(0.05, "m/s", "std of the INS surge ground velocity measurement", gt=0.0, le=10.0)
    r_v_ins_mps: float = P(0.05, "m/s", "std of the INS sway ground velocity measurement", gt=0.0, le=10.0)
    r_gyro_radps: float = P(0.0037, "rad/s", "std of the gyro yaw rate per sample", gt=0.0, le=1.0)
    r_pos_ins_m: float = P(1.0, "m", "std of the INS position measurement per axis", gt=0.0, le=1e4)
    r_du_ins_mps: float = P(0.01, "m/s", "with INS feedback: std of the INS surge velocity increment "
                            "over one step", gt=0.0, le=10.0)
    r_dv_ins_mps: float = P(0.01, "m/s", "with INS feedback: std of the INS sway velocity increment "
                            "over one step", gt=0.0, le=10.0)
    r_dpos_ins_m: float = P(0.001, "m", "with INS feedback: std of the INS position increment over one step",
                            gt=0.0, le=100.0)
    r_psi_ahrs_rad: float = P(0.0175, "rad", "std of the AHRS heading (data sheet: 1 deg)", gt=0.0, le=1.0)
    p0_u_mps: float = P(0.1, "m/s", "initial std of u", gt=0.0, le=10.0)
    p0_v_mps: float = P(0.05, "m/s", "initial std of v", gt=0.0, le=10.0)
    p0_r_radps: float = P(0.005, "rad/s", "initial std of r", gt=0.0, le=1.0)
    p0_pos_m: float = P(2.0, "m", "initial std of north and east", gt=0.0, le=1e4)
    p0_psi_rad: float = P(0.0175, "rad", "initial std of the heading", gt=0.0, le=3.2)
    p0_vc_mps: float = P(0.1, "m/s", "initial std of the current speed", gt=0.0, le=2.0)


class BaselineConfig(Section):
    """INS + 3-DOF NLDM error-state EKF (the paper's comparison): noise of its error model and of the model aiding."""

    model_velocity_std_mps: float = P(0.05, "m/s", "std of the 3-DOF model's water velocity as an aiding "
                                      "measurement, per NED axis", gt=0.0, le=10.0)
    accel_noise_mps2_rthz: float = P(0.0006, "m/s^2/sqrt(Hz)", "accelerometer white noise density "
                                     "(INS velocity random walk)", gt=0.0, le=1.0)
    accel_bias_std_mps2: float = P(0.045, "m/s^2", "std of the horizontal accelerometer biases (turn-on and "
                                   "the AHRS roll/pitch error's gravity leak)",
                                   gt=0.0, le=10.0)
    accel_bias_time_s: float = P(60.0, "s", "correlation time of the bias states", gt=1.0, le=1e6)
    heading_error_std_rad: float = P(0.0175, "rad", "stationary std of the AHRS heading-error state",
                                     gt=0.0, le=1.0)
    heading_error_time_s: float = P(300.0, "s", "correlation time of the heading-error state", gt=1.0, le=1e6)
    q_current_mps_rthz: float = P(0.0003, "m/s/sqrt(s)", "driving noise density of each NED current "
                                  "component (Gauss-Markov at nav.current_mu_per_s)", gt=0.0, le=1.0)
    p0_pos_m: float = P(2.0, "m", "initial std of the INS position errors", gt=0.0, le=1e4)
    p0_vel_mps: float = P(0.05, "m/s", "initial std of the INS velocity errors", gt=0.0, le=10.0)
    p0_current_mps: float = P(0.1, "m/s", "initial std of each NED current component", gt=0.0, le=2.0)


class NavConfig(Section):
    dt_s: float = P(0.01, "s", "filter step = AHRS period", gt=1e-4, le=1.0)
    u0_mps: float = P(1.9, "m/s", "VDNM operating-point surge speed", gt=0.1, le=5.0)
    n0_rpm: float = P(500.0, "rpm", "VDNM operating-point shaft speed", gt=1.0, le=5000.0)
    relinearise_deg: float = P(6.0, "deg", "rebuild the VDNM when |psi - psi0| exceeds this (paper)",
                               gt=0.1, le=90.0)
    psi0_quantum_deg: float = P(0.5, "deg", "operating-point heading grid: rebuilt models are cached by it",
                                gt=0.0, le=1.0)
    model_cache_size: int = P(4096, "-", "operating points kept in the VDNM cache", ge=1, le=100000)
    current_mu_per_s: float = P(0.0, "1/s", "VDNM current-speed Gauss-Markov rate (0: random walk)",
                                ge=0.0, le=1.0)
    current_speed0_mps: float = P(0.2, "m/s", "filter's initial current speed V_c", ge=0.0, le=2.0)
    current_direction_deg: float = P(100.0, "deg", "current direction beta_c the VDNM is built with "
                                     "(identified before the mission; where the water flows to)",
                                     ge=-360.0, le=360.0)
    gps_variance_m2: float = P(5.26, "m^2", "GPS update variance per axis (paper)", gt=0.0, le=1e4)
    use_gps: bool = True
    gps_timeout_s: float = P(3.0, "s", "NavEstimate flags NO_GPS when no fix was used for this long",
                             gt=0.0, le=1e5)
    ins_feedback: bool = True  # reset the INS to the MA-INS estimate after each update (false: open loop, as the paper)
    actuator_lag: bool = True  # pass n and delta through the vehicle file's actuator models first
    surge_follows_speed: bool = Field(True, description="the MA-INS's surge row follows the NLDM's surge force at "
                                      "the estimated speed (false: the paper's linear row at u0)")
    off_point_gate_mps: float = P(0.5, "m/s", "|u - u0| beyond which the sway-yaw linearisation is not trusted",
                                  gt=0.0, le=5.0)
    off_point_q_factor: float = P(100.0, "-", "sway and yaw-rate process noise multiplied by this beyond the gate",
                                  ge=1.0, le=1e6)
    # Error states: the AHRS heading error and the GPS error are slow Gauss-Markov processes (the sensor
    # model), which the paper's filter takes for white noise, 100 and 1 times a second: it then believes
    # the average of thousands of correlated readings, and its covariance is 10 times too small.
    bias_states: bool = Field(True, description="the MA-INS carries the AHRS heading error, the GPS error "
                              "(north, east) as first-order Gauss-Markov states and the current across beta_c")
    heading_bias_std_deg: float = P(0.35, "deg", "stationary std of the AHRS heading error state while a learnt "
                                    "deviation curve (B..E) corrects the AHRS: the sensor model's 0.3 deg "
                                    "Gauss-Markov and the learnt curve's residual (0.18 deg RMS)",
                                    gt=0.0, le=30.0)
    heading_bias_uncalibrated_std_deg: float = P(
        1.04, "deg", "stationary std of the AHRS heading error state while no learnt curve (B..E) corrects the AHRS: "
        "the uncorrected compass, its deviation curve (1 deg RMS over headings) with its 0.3 deg Gauss-Markov; "
        "the fed-back INS is then turned by the AHRS heading less that state, so the GPS track sees it",
        gt=0.0, le=30.0)
    heading_bias_time_s: float = P(300.0, "s", "correlation time of the AHRS heading error (the sensor model's 300 s)",
                                   gt=1.0, le=1e6)
    gps_correlated_fraction: float = P(0.8, "-", "share of gps_variance_m2 that is the GPS error state (the sensor "
                                       "model: most of it time-correlated); the rest is the white update variance",
                                       ge=0.0, lt=1.0)
    gps_correlation_time_s: float = P(60.0, "s", "correlation time of the GPS error (the sensor model's 60 s)",
                                    gt=1.0, le=1e6)
    max_gap_s: float = P(1.0, "s", "longest IMU gap bridged by repeated predictions; longer ones re-anchor",
                         gt=0.0, le=60.0)
    spd_check_every: int = P(100, "steps", "Cholesky test of the covariance every this many steps",
                             ge=1, le=1000000)
    # the circle's fits (the current, the deviation curve) and the straight legs' (its offset) run beside the
    # tick, not in it; their result acts at a sample the data fixes, so every run of the same data is the same
    fit_apply_delay_s: float = P(10.0, "s", "a manoeuvre's fits act from the first sample this long after it ends "
                                 "(the tick waits, and says so, if one is not done by then). Measured: the 30-minute "
                                 "circle's fits take 45-60 ms of CPU, 0.2-3.7 s of wall time on a 2-core x86 under "
                                 "a load of 12; a Raspberry Pi 4 is about 3x slower a core", ge=0.0, le=600.0)
    noise: MainsNoiseConfig = MainsNoiseConfig()
    baseline: BaselineConfig = BaselineConfig()
    current_id: CurrentIdConfig = CurrentIdConfig()
    heading_cal: HeadingCalConfig = HeadingCalConfig()


# --------------------------------------------------------------------------------------------------
# Guidance (LOS), control (PID autopilot), mission (state machine): owned by app/guidance, app/control, app/mission
# --------------------------------------------------------------------------------------------------


class GuidanceConfig(Section):
    lookahead_m: float = P(40.0, "m", "line-of-sight lookahead distance", gt=0.5, le=500.0)
    acceptance_radius_m: float = P(10.0, "m", "waypoint acceptance radius", gt=0.1, le=500.0)
    heading_rate_limit_degps: float = P(0.8, "deg/s", "heading reference rate limit (paper)", gt=0.0, le=4.0)
    min_leg_m: float = P(100.0, "m", "minimum distance between manoeuvres (paper)", ge=0.0, le=10000.0)
    short_leg_policy: Literal["warn", "refuse"] = "warn"
    max_range_m: float = P(5000.0, "m", "waypoints beyond this range from the origin are refused",
                           gt=0.0, le=1e6)
    max_depth_m: float = P(10.0, "m", "deepest depth the hull is rated for", gt=0.0, le=10.0)
    depth_rate_limit_mps: float = P(0.2, "m/s", "rate limit of the depth reference (gentle dives)",
                                    gt=0.0, le=2.0)
    # corners and the current (app/guidance/fillet.py, app/guidance/current.py)
    fillet_turns: bool = Field(True, description="each corner flown through as an arc of the turn radius the "
                               "heading-rate limit allows, reached at the arc's midpoint; off: each leg a line "
                               "to the point, reached within the acceptance radius")
    loop_turns: bool = Field(True, description="with fillet_turns, a crossing too short for the fillets at its "
                             "two corners (turning the same way) flown as one loop of the full turn radius outside "
                             "the pattern (app/guidance/loop.py); off: its two fillets shrunk to share the leg")
    turn_speed_mps: float = P(1.9, "m/s", "speed through the water the turn radius is planned for when no faster "
                              "speed is estimated or commanded (the paper's cruise)", gt=0.1, le=5.0)
    turn_radius_margin: float = P(1.1, "-", "fillet radius over the smallest the rate limit allows: headroom for "
                                  "the cross-track loop inside the turn", ge=1.0, le=3.0)
    restart_straight_m: float = P(0.0, "m", "straight kept before the arc of a leg flown from rest (after a stop, "
                                  "or the launch): the thruster restarts and the cross-track loop takes the line "
                                  "before the turn begins", ge=0.0, le=1000.0)
    plan_current_mps: float = P(0.2, "m/s", "current (any direction) a plan's fillets are checked for when no "
                                "current is identified", ge=0.0, le=1.5)
    current_feedforward: bool = Field(True, description="the LOS course made good over the ground: the crab "
                                      "angle of the estimated current fed forward (plain LOS while it is unknown)")
    integral_los: bool = Field(True, description="integral LOS: an integral of the cross-track offset in the "
                               "LOS angle (removes a constant offset the feed-forward leaves)")
    current_std_max_mps: float = P(0.05, "m/s", "the crab feed-forward is used only while the current speed's "
                                   "std is within this", ge=0.0, le=1.0)
    ilos_gain: float = P(0.5, "-", "integral LOS gain sigma: the integral state's weight in the LOS offset",
                         gt=0.0, le=2.0)
    ilos_limit_m: float = P(50.0, "m", "clamp of the integral LOS state (anti-windup)", gt=0.0, le=500.0)
    ilos_band_m: float = P(5.0, "m", "the integral LOS integrates only while the cross-track offset is within this "
                           "(anti-windup: not the approach to a line after a turn)", gt=0.0, le=500.0)


class PidConfig(Section):
    kp: float = P(1.0, "-", "proportional gain", ge=0.0, le=1e3)
    ki: float = P(0.0, "1/s", "integral gain", ge=0.0, le=1e3)
    kd: float = P(0.0, "s", "derivative gain (on the measured rate)", ge=0.0, le=1e3)
    output_limit: float = P(0.5236, "rad", "saturation of the output", gt=0.0, le=1.0)
    integrator_limit: float = P(0.2, "rad", "anti-windup clamp of the integral term", ge=0.0, le=1.0)
    output_rate_limit: float = P(0.0, "rad/s", "slew limit of the output (servo rate); 0: none",
                                 ge=0.0, le=100.0)
    feedforward: float = P(0.0, "s", "output per unit of the reference's rate (steady-turn feed-forward)",
                           ge=0.0, le=1e3)
    integral_band: float = P(0.0, "-", "integrate only while |error| is within this band; 0: always",
                             ge=0.0, le=1e3)


class ControlConfig(Section):
    # heading -> rudder: error in rad, output rudder rad; kd multiplies (r_ref - r), r the measured yaw rate
    heading: PidConfig = PidConfig(kp=0.6, ki=0.01, kd=0.5, integrator_limit=0.1, output_rate_limit=0.5236,
                                   feedforward=7.3, integral_band=0.087)
    # depth -> pitch reference (outer loop): error in m, output pitch reference in rad (nose down < 0 dives)
    depth: PidConfig = PidConfig(kp=0.1, ki=0.005, kd=0.0, output_limit=0.26, integrator_limit=0.1,
                                 integral_band=0.5)
    # pitch -> stern plane (inner loop): error theta - theta_ref in rad, kd on the measured pitch rate q
    pitch: PidConfig = PidConfig(kp=2.0, ki=0.0, kd=2.0, output_rate_limit=0.5236)
    thruster_mode: Literal["on_off", "rpm_setpoint"] = "on_off"
    thruster_rpm: float = P(500.0, "rpm", "shaft speed when the thruster is switched on", ge=0.0, le=5000.0)
    rpm_per_mps: float = P(263.0, "rpm/(m/s)", "rpm setpoint per m/s of a speed command (rpm_setpoint mode)",
                           gt=0.0, le=5000.0)


class MissionConfig(Section):
    current_id_enable: bool = Field(True, description="MISSION_START flies the circle manoeuvre first and "
                                    "identifies the current from it (the paper's procedure), then the items")
    current_id_rudder_rad: float = P(0.45, "rad", "rudder held during the circle manoeuvre (paper)",
                                     gt=0.0, le=0.5236)
    current_id_rpm: float = P(500.0, "rpm", "shaft speed during the circle manoeuvre", gt=0.0, le=5000.0)
    current_id_duration_s: float = P(1800.0, "s", "length of the circle manoeuvre (the 2 deg direction goal needs "
                                     "about 30 min at 0.1 m/s with the sensor model's GPS error)", gt=10.0, le=7200.0)
    current_id_turns: float = P(0.0, "turns", "end the circle manoeuvre after this many turns; 0: duration",
                                ge=0.0, le=100.0)
    transit_s: float = P(0.0, "s", "straight surface leg the mission flies first, whatever its items' depths (a "
                         "transit with GPS before the dive; the turn onto it not counted): once the GPS rows hold this "
                         "much straight leg the vehicle learns the heading offset A from them against the circle's "
                         "current (nav.heading_cal), corrects from then on and dives; 0: none", ge=0.0, le=3600.0)
    transit_max_s: float = P(1200.0, "s", "the transit ends at the latest this long after the mission starts, "
                             "straight or not (A then learnt from what it has)", gt=0.0, le=7200.0)
    abort_stern_plane_rad: float = P(-0.5236, "rad", "stern plane held on ABORT (negative: nose up, rise)",
                                     ge=-0.5236, le=0.0)
    surface_depth_m: float = P(0.5, "m", "COMPLETE drives up on the thruster until shallower than this",
                               ge=0.0, le=10.0)
    default_loiter_s: float = P(60.0, "s", "stop length of a NAV_LOITER_TIME item whose param1 is 0",
                                ge=0.0, le=3600.0)
    nav_loss_abort_s: float = P(5.0, "s", "ABORT when the navigation estimate has been unusable this long",
                                gt=0.0, le=600.0)
    ahrs_timeout_s: float = P(5.0, "s", "no AHRS sample for this long (wall clock): failsafe ABORT; longer than the "
                              "MTi driver's reconnect, so a cable pulled and put back only pauses the outputs",
                              gt=0.1, le=600.0)


# --------------------------------------------------------------------------------------------------
# Links (MAVLink to the autopilot and to the ground stations; serial devices): owned by drivers/ and app/services.
# The drivers' own sections (links.gps, links.mti, the driver's part of links.autopilot) are declared in
# drivers/vocab/link_settings.py; the app's parts of the autopilot table and the ground-station face here.
# --------------------------------------------------------------------------------------------------


class AutopilotEmulatorConfig(Section):
    """sim/autopilot_emulator.py: the ArduPilot parameters the simulated autopilot runs with."""

    sysid: int = P(1, "-", "the emulated autopilot's MAVLink system id (SYSID_THISMAV)", ge=1, le=255)
    override_timeout_s: float = P(3.0, "s", "RC_OVERRIDE_TIME: overrides end this long after the last one",
                                  gt=0.0, le=120.0)
    telemetry_rate_hz: float = P(10.0, "Hz", "SERVO_OUTPUT_RAW, SYS_STATUS and SCALED_PRESSURE rate",
                                 gt=0.1, le=100.0)
    heartbeat_rate_hz: float = P(1.0, "Hz", "the emulated autopilot's HEARTBEAT rate", gt=0.1, le=50.0)
    # the SITL's --capture (sim/capture.py): the autopilot's side as a ground station and its own log record it
    attitude_rate_hz: float = P(10.0, "Hz", "ATTITUDE rate in the capture's tlog (ArduSub's EXTRA1 stream, "
                                "SRn_EXTRA1 at its 10 Hz top)", gt=0.1, le=100.0)
    dataflash_rate_hz: float = P(10.0, "Hz", "RCOU and ATT records in the capture's DataFlash log (ArduSub's "
                                 "10 Hz logging loop)", gt=0.1, le=100.0)
    gps_rate_hz: float = P(5.0, "Hz", "the autopilot's own GPS records in the capture's DataFlash log "
                           "(GPS_RATE_MS 200)", gt=0.1, le=20.0)
    battery_v: float = P(24.0, "V", "battery voltage reported in SYS_STATUS (paper: 24 V lead-acid pack)",
                         ge=0.0, le=100.0)


class NavFeedConfig(Section):
    """The navigation feed to the autopilot's EKF (app/services/nav_feed.py): the steering strategy's estimate
    sent as external navigation, after SET_GPS_GLOBAL_ORIGIN, so the autopilot's own modes and the ground
    station's map agree with the MA-INS. Off by default: the autopilot must be set up for it (docs/vehicle.md)."""

    enable: bool = Field(False, description="send the estimate to the autopilot (ArduSub: EK3_SRC1_POSXY = 6 "
                         "ExternalNav with VISO_TYPE, or GPS_TYPE = 14 for gps_input)")
    message: Literal["odometry", "vision_position_estimate", "gps_input"] = Field(
        "odometry", description="ODOMETRY (ArduPilot's preferred external-navigation message), "
        "VISION_POSITION_ESTIMATE (position and attitude only) or GPS_INPUT (the estimate as a MAVLink GPS)")
    rate_hz: float = P(5.0, "Hz", "messages per second of navigation time (ArduPilot asks for 4 Hz or more)",
                       ge=1.0, le=50.0)
    depth_std_m: float = P(0.05, "m", "std of the depth sent (the pressure sensor's)", gt=0.0, le=10.0)
    attitude_std_rad: float = P(0.0035, "rad", "std of the roll and pitch sent (the AHRS's; 0.2 deg)",
                                gt=0.0, le=1.0)
    max_std_m: float = P(50.0, "m", "horizontal std at which the quality sent reaches 1 %; an estimate less "
                         "certain than this is not sent (counted as unhealthy)", gt=0.0, le=1e5)


class AutopilotConfig(AutopilotLinkConfig):
    """``links.autopilot``: the autopilot driver's settings (``AutopilotLinkConfig``), the simulated autopilot's
    parameters and the navigation feed to the autopilot's EKF."""

    emulator: AutopilotEmulatorConfig = AutopilotEmulatorConfig()
    nav_feed: NavFeedConfig = NavFeedConfig()


class GcsConfig(Section):
    """The ground-station face (app/services/gcs.py): to QGroundControl, MAVProxy and MAVSDK the app is the
    vehicle (docs/ground-station.md)."""

    sysid: int = P(1, "-", "the vehicle's MAVLink system id toward the ground stations", ge=1, le=254)
    compid: int = P(1, "-", "its component (1: MAV_COMP_ID_AUTOPILOT1; QGroundControl builds a vehicle only "
                    "from component 1)", ge=1, le=255)
    allowed_sysids: tuple[int, ...] = Field(
        (255, 245), description="ground-station system ids allowed to command, set parameters and missions "
        "(255: QGroundControl, MAVProxy; 245: MAVSDK); others are ignored and counted")
    heartbeat_rate_hz: float = P(1.0, "Hz", "HEARTBEAT rate (MAVSDK drops a vehicle after 3 s without one)",
                                 ge=1.0, le=10.0)
    failsafe_timeout_s: float = P(5.0, "s", "no HEARTBEAT from any allowed ground station for this long: GCS "
                                  "link lost (FS_GCS_TIMEOUT_S)", ge=1.0, le=600.0)
    failsafe_action: int = P(0, "-", "on GCS link loss: 0 carry on, 1 abort, 2 surface (FS_GCS_ACTION)",
                             ge=0, le=2)
    param_file: str = Field("out/params.toml", description="where accepted PARAM_SET values persist (a "
                            "restart loads them); relative paths from the working folder")
    signing_key_file: str = Field("", description="MAVLink 2 signing on every ground-station link: a file "
                                  "holding a passphrase on one line (the key is its SHA-256, as MAVProxy's "
                                  "'signing key' and QGroundControl make it) or the 32-byte key itself; empty: "
                                  "signing off. Relative paths from the working folder (drivers/mavlink_signing.py)")
    require_signing: bool = Field(True, description="with a key: unsigned messages are refused and counted "
                                  "(RADIO_STATUS from the telemetry radio excepted); false lets them in too, "
                                  "for a ground station that cannot sign (MAVSDK), on the bench only. Bad "
                                  "signatures and replays are refused and what the vehicle sends is signed "
                                  "either way")


class LinksConfig(Section):
    mti_uri: str = "serial:/dev/ttyUSB0:115200"
    mti: MtiLinkConfig = MtiLinkConfig()
    gps_uri: str = "serial:/dev/ttyUSB1:4800"
    gps: GpsLinkConfig = GpsLinkConfig()
    autopilot_uri: str = "udpout:127.0.0.1:14555"
    autopilot: AutopilotConfig = AutopilotConfig()
    gcs_uris: tuple[str, ...] = Field(("udpout:127.0.0.1:14550",),
                                      description="ground-station links, one or more (QGroundControl and "
                                      "MAVProxy listen on udp 14550)")
    gcs: GcsConfig = GcsConfig()


class LogConfig(Section):
    """Where ``hrc-auv run`` puts its run folders when ``--out`` is not given, and how much they may take
    (``app/log_cap.py``; on the vehicle the systemd unit's working folder holds them, config/deploy)."""

    runs_dir: str = Field("out/runs", description="folder of the run folders (one per start, named by its UTC "
                          "time) when --out is not given; relative paths from the working folder")
    max_total_mib: float = P(0.0, "MiB", "cap on the run folders in runs_dir: at each start the oldest are "
                             "deleted until the rest take at most this (the run starting comes on top); 0: no "
                             "cap", ge=0.0, le=1e8)
    tlog_time: Literal["fixed", "utc"] = Field(
        "fixed", description="the run.tlog's record times: fixed, navigation time on 2024-01-01 (the same bytes "
        "for the same input: the SITL, lockstep); utc, UTC from the system clock and then the GPS, with the "
        "mapping to navigation time in the log (the vehicle: its log lines up with QGroundControl's and the "
        "autopilot's). A replay reads the same either way (app/services/recorder.py)")


class Config(Section):
    vehicle: VehicleConfig = VehicleConfig()
    environment: EnvironmentConfig = EnvironmentConfig()
    sensors: SensorsConfig = SensorsConfig()
    sim: SimConfig = SimConfig()
    nav: NavConfig = NavConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    control: ControlConfig = ControlConfig()
    mission: MissionConfig = MissionConfig()
    links: LinksConfig = LinksConfig()
    log: LogConfig = LogConfig()


# --------------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------------


class ConfigError(ValueError):
    """A config value was refused; the message names the key, the value and the allowed range."""


def _field_info(model: type[BaseModel], loc: tuple[Any, ...]) -> tuple[Any, str]:
    """Walk the schema along ``loc`` and return (FieldInfo or None, unit)."""
    cls: Any = model
    info = None
    for part in loc:
        if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or part not in cls.model_fields:
            return info, ""
        info = cls.model_fields[part]
        cls = info.annotation
    unit = ""
    if info is not None and isinstance(info.json_schema_extra, dict):
        unit = str(info.json_schema_extra.get("unit", ""))
    return info, unit


def field_bounds(info: Any) -> tuple[Any, bool, Any, bool]:
    """A schema field's bounds as ``(lo, lo_open, hi, hi_open)`` (None: unbounded), from its pydantic
    constraints, as declared (int or float): for the error texts here and the MAVLink parameter table
    (``app/params.py``)."""
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        for name in ("ge", "gt", "le", "lt"):
            v = getattr(m, name, None)
            if v is None:
                continue
            if name in ("ge", "gt"):
                lo, lo_open = v, name == "gt"
            else:
                hi, hi_open = v, name == "lt"
    return lo, lo_open, hi, hi_open


def _bounds_text(info: Any, unit: str) -> str:
    if info is None:
        return ""
    lo, lo_open, hi, hi_open = field_bounds(info)
    if lo is None and hi is None:
        return ""
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    return (f"allowed {left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
            f"{' ' + unit if unit else ''}")


def format_validation_error(err: ValidationError, model: type[BaseModel] = Config, source: str = "") -> str:
    lines = []
    for e in err.errors():
        loc = tuple(e["loc"])
        key = ".".join(str(p) for p in loc)
        if e["type"] == "extra_forbidden":
            lines.append(f"{source}unknown key {key!r} (value {e.get('input')!r}): not a parameter of this schema")
            continue
        info, unit = _field_info(model, loc)
        bounds = _bounds_text(info, unit)
        msg = f"{source}key {key!r}: value {e.get('input')!r} refused: {e['msg']}"
        if bounds:
            msg += f"; {bounds}"
        lines.append(msg)
    return "\n".join(lines)


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Profiles layer over the base: tables merge key by key, other values replace."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as e:
        raise ConfigError(f"config file not found: {path}") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e
    except UnicodeDecodeError as e:  # tomllib decodes the bytes before parsing them: not TOML either (make fuzz)
        raise ConfigError(f"{path}: not valid TOML: not UTF-8 text ({e})") from e
    except RecursionError as e:  # tomllib recurses per nested array or inline table (make fuzz)
        raise ConfigError(f"{path}: not valid TOML: arrays or tables nested too deep") from e


def profile_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return CONFIG_DIR / "profiles" / f"{name_or_path}.toml"


def load_config(path: str | Path | None = None, profiles: list[str] | tuple[str, ...] = (),
                overrides: dict[str, Any] | None = None) -> Config:
    """Load the vehicle file, layer the named profiles (names in config/profiles or paths) and overrides."""
    base_path = Path(path) if path is not None else DEFAULT_VEHICLE_FILE
    data = read_toml(base_path)
    for prof in profiles:
        data = deep_merge(data, read_toml(profile_path(prof)))
    if overrides:
        data = deep_merge(data, overrides)
    return config_from_dict(data, source=f"{base_path.name}: ")


def config_from_dict(data: dict[str, Any], source: str = "") -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, Config, source)) from None


def replace(cfg: Config, overrides: dict[str, Any]) -> Config:
    """A copy of ``cfg`` with nested overrides, validated like a file."""
    return config_from_dict(deep_merge(cfg.model_dump(), overrides))
