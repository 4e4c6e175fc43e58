"""Identification and calibration from a run's log: the sea current from a circle manoeuvre
(``identify``), the MA-INS's Q and R by EM (``noise``), the AHRS heading deviation curve (``heading``).

Libraries: non-printing, no argparse, refusals as ``tools.errors.InputError`` subclasses.
"""
