"""Offline estimation: computations the tools run on recorded runs, never the vehicle.

EM calibration of the MA-INS's Q and R (``em``, and ``em_problem``: a recorded run as EM's linear Gaussian
model, EM's result as a calibration file's contents) and the 2D Kolmogorov-Smirnov test that judges a
run's estimates against its GPS fixes (``ks2d``). Pure like the rest of ``app.nav`` (no files, no clock);
the onboard modules do not import this package (an import-linter contract in pyproject.toml), so the
vehicle carries only what reading a calibration needs (``app.nav.calibration_data``,
``app.nav.calibration_io``).
"""
