"""Depth from absolute pressure and back: the one sea-water convention of the project.

``press_abs_hPa = (101325 + rho g depth) / 100`` with rho = 1025 kg/m^3 and g = 9.81 m/s^2, below a
standard-atmosphere sea surface. The autopilot driver reads SCALED_PRESSURE with it, the tlog codec writes and
reads depth samples with it and the simulated autopilot reports its depth with it, so the three agree.
"""

from __future__ import annotations

SEA_LEVEL_PRESSURE_PA = 101325.0
WATER_DENSITY_KGPM3 = 1025.0
GRAVITY_MPS2 = 9.81


def depth_to_press_abs_hpa(depth_m: float) -> float:
    """Absolute pressure (hPa) at ``depth_m`` below a standard-atmosphere sea surface, sea water."""
    return (SEA_LEVEL_PRESSURE_PA + WATER_DENSITY_KGPM3 * GRAVITY_MPS2 * depth_m) / 100.0


def press_abs_hpa_to_depth_m(press_abs_hpa: float) -> float:
    """Inverse of ``depth_to_press_abs_hpa``."""
    return (press_abs_hpa * 100.0 - SEA_LEVEL_PRESSURE_PA) / (WATER_DENSITY_KGPM3 * GRAVITY_MPS2)
