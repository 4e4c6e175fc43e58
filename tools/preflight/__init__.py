"""Before a dive: the doctor's checks (``checks``), its rows and table (``rows``), and the ground-station
identity check (``identity``). ``run_doctor(cfg, param_file)`` runs every check and returns the rows; nothing
here prints."""

from tools.preflight.checks import (
    APP_CPU_BUDGET_PCT,
    CLOCK_TOLERANCE_S,
    app_cpu_row,
    app_cpu_rows,
    check_gcs,
    clock_row,
    diagnose,
    listen_gcs,
    mti_rate_row,
    mti_status_row,
    override_time_row,
    param_rows,
    run_doctor,
)
from tools.preflight.identity import Heard, identity_rows
from tools.preflight.rows import FAIL, OK, WARN, Row, table

__all__ = [
    "APP_CPU_BUDGET_PCT",
    "CLOCK_TOLERANCE_S",
    "FAIL",
    "OK",
    "WARN",
    "Heard",
    "Row",
    "app_cpu_row",
    "app_cpu_rows",
    "check_gcs",
    "clock_row",
    "diagnose",
    "identity_rows",
    "listen_gcs",
    "mti_rate_row",
    "mti_status_row",
    "override_time_row",
    "param_rows",
    "run_doctor",
    "table",
]
