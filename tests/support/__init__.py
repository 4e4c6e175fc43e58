"""Helpers shared by the scenario and system tests (not tests themselves)."""

from __future__ import annotations

import math
from collections.abc import Sequence


def on_compass_heading(true_rad: Sequence[float]) -> list[float]:
    """The simulator's deviation curve A..E (a function of the true heading) as a circle's fit sees it: the fit's
    regressors are the compass heading, which carries the constant A that a circle cannot see, so its harmonics
    are the true ones turned by A (2A for D, E): B' = B cos A + C sin A, C' = C cos A - B sin A,
    D' = D cos 2A + E sin 2A, E' = E cos 2A - D sin 2A (docs/statistical-tests.md, "The constant A")."""
    a = float(true_rad[0])
    b, c, d, e = (float(v) for v in true_rad[1:5])
    c1, s1, c2, s2 = math.cos(a), math.sin(a), math.cos(2 * a), math.sin(2 * a)
    return [a, b * c1 + c * s1, c * c1 - b * s1, d * c2 + e * s2, e * c2 - d * s2]
