"""The 2D KS test: fast D equals the brute force, p-values equal a hand computation, decisions, the CLI."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from app.nav.offline.ks2d import (
    Ks2dError,
    ks2d_statistic,
    ks2d_statistic_brute,
    ks2d_test,
    p_value_ff,
    p_value_matlab,
)

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

# ---------------------------------------------------------------------------------------------------
# D: fast sweep against the brute force
# ---------------------------------------------------------------------------------------------------


def _grid_points(max_n: int, levels: int) -> st.SearchStrategy[np.ndarray]:
    """Points on a small integer grid: many ties on each axis and duplicated points."""
    return st.integers(1, max_n).flatmap(
        lambda n: arrays(np.float64, (n, 2), elements=st.integers(0, levels - 1).map(float)))


@settings(max_examples=300, deadline=None)
@given(a=_grid_points(30, 4), b=_grid_points(30, 4))
def test_fast_d_equals_brute_force_with_ties(a: np.ndarray, b: np.ndarray) -> None:
    assert ks2d_statistic(a, b) == ks2d_statistic_brute(a, b)


@settings(max_examples=150, deadline=None)
@given(a=_grid_points(60, 12), b=_grid_points(60, 12))
def test_fast_d_equals_brute_force_sparser_grid(a: np.ndarray, b: np.ndarray) -> None:
    assert ks2d_statistic(a, b) == ks2d_statistic_brute(a, b)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n1=st.integers(1, 200), n2=st.integers(1, 200),
       dup=st.booleans())
def test_fast_d_equals_brute_force_continuous(seed: int, n1: int, n2: int, dup: bool) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n1, 2))
    b = rng.normal(size=(n2, 2)) * (1.0, 2.0) + (0.3, -0.1)
    if dup:  # points shared by both samples and repeated within one
        b[: min(n1, n2) // 2] = a[: min(n1, n2) // 2]
        a[n1 // 2:] = a[0]
    assert ks2d_statistic(a, b) == ks2d_statistic_brute(a, b)


def test_d_symmetric_and_invariant_to_increasing_maps() -> None:
    rng = np.random.default_rng(7)
    a = rng.normal(size=(300, 2))
    b = rng.normal(size=(250, 2)) + 0.2
    d = ks2d_statistic(a, b)
    assert ks2d_statistic(b, a) == d
    # D depends only on the order of the coordinates on each axis
    warp = lambda s: np.column_stack([np.exp(s[:, 0]), s[:, 1] ** 3])  # noqa: E731
    assert ks2d_statistic(warp(a), warp(b)) == d


def test_d_by_hand_with_ties() -> None:
    # A = {(0,0), (1,1)}, B = {(1,1), (2,2)}; fractions (A, B) -> |F1 - F2| per origin, inclusive counts:
    #   origin (0,0): Q1 x>=0,y>=0: 1, 1 -> 0;  Q2 x<=0,y>=0: 1/2, 0 -> .5;  Q3: 1/2, 0 -> .5;  Q4: same .5
    #   origin (1,1): Q1: 1/2, 1 -> .5;  Q2 x<=1,y>=1: 1/2, 1/2 -> 0;  Q3: 1, 1/2 -> .5;  Q4: 1/2, 1/2 -> 0
    #   origin (2,2): Q1: 0, 1/2 -> .5;  Q2: 0, 1/2 -> .5;  Q3: 1, 1 -> 0;  Q4: 0, 1/2 -> .5
    a = [(0.0, 0.0), (1.0, 1.0)]
    b = [(1.0, 1.0), (2.0, 2.0)]
    assert ks2d_statistic(a, b) == 0.5
    assert ks2d_statistic_brute(a, b) == 0.5


# ---------------------------------------------------------------------------------------------------
# p-values against a hand computation
# ---------------------------------------------------------------------------------------------------


def test_p_values_by_hand_on_a_small_case() -> None:
    # A = (0,0), (1,2), (2,1), (3,3); B = A + 10: fully separated, so at the origin (3,3) quadrant Q3
    # holds all of A and none of B: D = 1.
    a = np.array([(0.0, 0.0), (1.0, 2.0), (2.0, 1.0), (3.0, 3.0)])
    b = a + 10.0
    r = ks2d_test(a, b)
    assert r.D == 1.0
    assert (r.n1, r.n2) == (4, 4)
    # Pearson r of A: means 1.5, 1.5; dx = (-1.5, -.5, .5, 1.5), dy = (-1.5, .5, -.5, 1.5)
    #   Sxy = 2.25 - .25 - .25 + 2.25 = 4, Sxx = Syy = 5  ->  r1 = 0.8; B is A shifted: r2 = 0.8
    # Ne = 4*4/8 = 2, sqrt(Ne) = 1.414213562
    # Fasano-Franceschini: sqrt(1 - r^2) = sqrt(1 - 0.64) = 0.6; 0.25 - 0.75/1.414213562 = -0.280330086
    #   lambda = 1.414213562 * 1 / (1 + 0.6 * -0.280330086) = 1.414213562 / 0.831801948 = 1.700181...
    #   Q_KS(lambda) = 2 sum_{j>=1} (-1)^(j-1) exp(-2 j^2 lambda^2), lambda^2 = 2.890616...
    lam = 1.414213562373095 / (1.0 + 0.6 * (0.25 - 0.75 / 1.414213562373095))
    assert lam == pytest.approx(1.700181, abs=1e-6)
    q_ks = 2.0 * sum((-1) ** (j - 1) * math.exp(-2.0 * j * j * lam * lam) for j in range(1, 50))
    assert q_ks == pytest.approx(0.006170, abs=1e-6)  # 2 (e^-5.78123 - e^-23.125 + ...)
    assert r.p_ff == pytest.approx(q_ks, rel=1e-9)
    # MATLAB: Ne^-0.9 = 2^-0.9 = 0.535887; 1 - 0.53 * 0.535887 = 0.715980
    #   Z = 1.414214 / 0.715980 = 1.975214; (Z - 0.5)^2 = 2.176257; p = 2 exp(-4.352514) = 0.025749
    z = 1.414213562373095 / (1.0 - 0.53 * 2.0 ** -0.9)
    assert z == pytest.approx(1.975214, abs=1e-6)
    assert r.p_matlab == pytest.approx(2.0 * math.exp(-2.0 * (z - 0.5) ** 2), rel=1e-12)
    assert r.p_matlab == pytest.approx(0.025749, abs=1e-6)
    assert r.reject and r.reject_ff


def test_matlab_p_value_is_clipped_at_0_2() -> None:
    assert p_value_matlab(0.0, 100, 100) == 0.2
    assert p_value_matlab(0.05, 100, 100) == 0.2  # Z = 0.36: 2 exp(-2 (Z-0.5)^2) > 1, clipped
    assert p_value_matlab(0.5, 100, 100) < 1e-6


def test_ff_p_value_decreases_with_d_and_correlation_matters() -> None:
    ps = [p_value_ff(d, 0.0, 0.0, 50, 50) for d in (0.0, 0.1, 0.2, 0.3, 0.5)]
    assert ps[0] == 1.0
    assert all(x > y for x, y in itertools.pairwise(ps))
    # r -> 1 makes the denominator 1: a larger lambda, a smaller p than uncorrelated samples
    assert p_value_ff(0.2, 1.0, 1.0, 50, 50) < p_value_ff(0.2, 0.0, 0.0, 50, 50)


# ---------------------------------------------------------------------------------------------------
# Decisions
# ---------------------------------------------------------------------------------------------------


def test_identical_samples_do_not_reject() -> None:
    a = np.random.default_rng(3).normal(size=(400, 2))
    r = ks2d_test(a, a.copy())
    assert r.D == 0.0
    assert r.p_ff == 1.0 and r.p_matlab == 0.2
    assert not r.reject and not r.reject_ff


def test_samples_from_the_same_distribution_do_not_reject() -> None:
    rng = np.random.default_rng(11)
    cov = [[4.0, 1.5], [1.5, 2.0]]
    r = ks2d_test(rng.multivariate_normal([0, 0], cov, 500), rng.multivariate_normal([0, 0], cov, 600))
    assert not r.reject and not r.reject_ff
    # seeded, so it cannot flake: p_ff 0.255 (p_matlab at its 0.2 clip). Unseeded, a true null would fail 5 % of
    # the time (alpha), which is why the seed stays
    assert r.p_ff > 0.05


@pytest.mark.parametrize("shift", [(0.5, 0.0), (0.0, -0.5), (0.4, 0.4)])
def test_shifted_samples_reject(shift: tuple[float, float]) -> None:
    rng = np.random.default_rng(5)
    r = ks2d_test(rng.normal(size=(500, 2)), rng.normal(size=(500, 2)) + shift)
    assert r.reject and r.reject_ff
    # seeded: p_ff 8e-10, 1e-5 and 3e-13 for the three shifts, two decades and more below the threshold
    assert r.p_ff < 1e-3


def test_bad_samples_are_refused() -> None:
    ok = np.zeros((3, 2))
    with pytest.raises(Ks2dError, match="shape"):
        ks2d_test(np.zeros((3, 3)), ok)
    with pytest.raises(Ks2dError, match="empty"):
        ks2d_test(np.zeros((0, 2)), ok)
    with pytest.raises(Ks2dError, match="not finite, first at row 1"):
        ks2d_test(ok, [(0.0, 0.0), (np.nan, 1.0)])
    with pytest.raises(Ks2dError, match="alpha"):
        ks2d_test(ok, ok, alpha=1.5)


# ---------------------------------------------------------------------------------------------------
# CLI: hrc-auv ks2d
# ---------------------------------------------------------------------------------------------------


@pytest.fixture
def cli():
    """The real entry point (it imports only the module of the subcommand it is given)."""
    import tools.cli

    return tools.cli.main


def _write(path, rows, header: str | None = "north_m,east_m"):
    lines = ([header] if header else []) + [f"{x},{y}" for x, y in rows]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_cli_json(tmp_path, cli, capsys) -> None:
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(80, 2)), rng.normal(size=(70, 2)) + 2.0
    pa = _write(tmp_path / "a.csv", a)
    pb = _write(tmp_path / "b.csv", b, header=None)
    assert cli(["ks2d", pa, pb, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    ref = ks2d_test(a, b)
    assert out["D"] == pytest.approx(ref.D) and out["n1"] == 80 and out["n2"] == 70
    assert out["p_ff"] == pytest.approx(ref.p_ff) and out["p_matlab"] == pytest.approx(ref.p_matlab)
    assert out["reject"] is True


def test_cli_text(tmp_path, cli, capsys) -> None:
    a = [(0.0, 0.0), (1.0, 2.0), (2.0, 1.0), (3.0, 3.0)]
    pa = _write(tmp_path / "a.csv", a)
    assert cli(["ks2d", pa, pa]) == 0
    out = capsys.readouterr().out
    assert "D         0.000000" in out and "n1        4" in out and "not rejected" in out


@pytest.mark.parametrize(("content", "expect"), [
    ("x,y\n1,2\n3,abc\n", "line 3: not numeric"),
    ("x,y\n1,2\n\n3,4,5\n", "line 4: expected 2 columns, got 3"),
    ("1,2\n3\n", "line 2: expected 2 columns, got 1"),
    ("x,y\n1,nan\n", "line 2: value not finite"),
    ("x,y\n", "no data lines"),
])
def test_cli_malformed_file_names_file_and_line(tmp_path, cli, capsys, content: str, expect: str) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    good = _write(tmp_path / "good.csv", [(0.0, 0.0), (1.0, 1.0)])
    assert cli(["ks2d", good, str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and expect in err


def test_cli_missing_file(tmp_path, cli, capsys) -> None:
    good = _write(tmp_path / "good.csv", [(0.0, 0.0)])
    assert cli(["ks2d", str(tmp_path / "nope.csv"), good]) == 2
    assert "nope.csv: no such file" in capsys.readouterr().err
