"""Identification against an independent simulator: a HopsanCLI record (tests/data/, made by
scripts/hopsan_cases.py's ``openloop-multisine`` case) of tunebench's default plant, open loop,
answering tunebench's identification multisine; fitted from a base scenario with other values.

Hopsan's record has no noise: its residual is the two tools' difference (tunebench holding the
input over each period, Hopsan's transmission lines, Hopsan's 7-digit CSV), correlated over
hundreds of samples, so the Gauss-Newton interval (2) is too narrow and the sandwich (3) is the
one to read (tunebench/identification/estimate.py).
"""

import math
from pathlib import Path

import pytest
from test_hopsan import _open_loop  # tests/ is on the path

from tunebench.identification import identify, read_record

RECORD = Path(__file__).parent / "data" / "hopsan_cli_openloop_multisine_record.csv"
# Hopsan's values (scripts/hopsan_cases.py: tunebench's PlantParams defaults)
TRUE = {"mass": 80.0, "viscous_damping": 80.0, "bulk_modulus": 1.5e8, "leakage": 9.0e-12,
        "valve_gain": 4.0e-5}  # fmt: skip
START = {"mass": 100.0, "viscous_damping": 120.0, "bulk_modulus": 1.2e8, "leakage": 2.0e-11,
         "valve_gain": 4.4e-5}  # fmt: skip


def _base(dt: float):
    """The circuit hopsan_cases.py builds, as tunebench's test_hopsan.py expresses it (no
    Coulomb friction, a 100 Hz / 0.7 spool, 6 MPa supply), with START as its plant."""
    return _open_loop(dt, **START)


@pytest.fixture(scope="module")
def record():
    return read_record(RECORD)


@pytest.fixture(scope="module")
def coloured(record):
    return identify([record], _base(2e-5), list(TRUE), covariance="coloured")


def test_hopsans_values_lie_in_the_coloured_95_percent_intervals(coloured):
    ident = coloured
    assert ident.converged, ident.message
    assert not ident.undetermined, ident.undetermined
    for p, truth in TRUE.items():
        lo, hi = ident.interval[p]
        assert lo < truth < hi, (p, ident.estimate[p], lo, hi)
        assert abs(ident.estimate[p] / truth - 1.0) < 0.01, (p, ident.estimate[p])
        assert hi / lo < 1.02, (p, lo, hi)  # an interval that says something
    assert ident.lag > 100  # the residual is model error, correlated over many samples


def test_the_white_noise_interval_is_too_narrow_for_model_error(record, coloured):
    """Same fit, Gauss-Newton's s^2 (J^T J)^-1: s^2 is the two tools' mismatch taken as white
    noise; its intervals are several times narrower and miss Hopsan's values."""
    white = identify([record], _base(2e-5), list(TRUE))
    for p in TRUE:
        assert white.estimate[p] == pytest.approx(coloured.estimate[p], rel=1e-12)
        assert white.log_std[p] < coloured.log_std[p] / 3.0, p
    missed = [p for p, v in TRUE.items() if not white.interval[p][0] < v < white.interval[p][1]]
    assert missed, "the white intervals hold every value: the test below says why they should not"


@pytest.mark.slow
def test_the_estimates_error_is_first_order_in_dt(record, coloured):
    """What the mismatch is: the estimates' error shrinks about 5x from dt = 1e-4 to 2e-5 s,
    tunebench's input held over each period (tests/test_hopsan.py), not a modelling error."""
    coarse = identify([record], _base(1e-4), list(TRUE))
    for p, truth in TRUE.items():
        ratio = math.log(coarse.estimate[p] / truth) / math.log(coloured.estimate[p] / truth)
        assert 3.0 < ratio < 8.0, (p, ratio)


SINGLE_ROD = Path(__file__).parent / "data" / "hopsan_cli_singlerod_openloop_multisine_record.csv"


def test_a_single_rod_record_of_hopsan(record):
    """scripts/hopsan_cases.py's ``singlerod-openloop-multisine`` (A2 = A1 / 2; the piston
    creeps 0.2 m over the 2 s, the areas' flows differ): the five values within 2e-3 of
    Hopsan's at dt = 1e-4 s (measured: 1.4e-3; 4.9e-4 at 2e-5, 3.3e-4 at 1e-5, so part of it is
    the step and part a floor of about 2e-4 that neither step removes). Its residual stays
    correlated over the whole record, and the fit says its coloured intervals cannot be
    trusted (they miss by a few 1e-4: not a test)."""
    rec = read_record(SINGLE_ROD)
    assert rec.x[-1] > 0.1  # the single rod's creep
    ident = identify([rec], _open_loop(1e-4, area_ratio=0.5, **START), list(TRUE),
                     covariance="coloured")  # fmt: skip
    assert ident.converged, ident.message
    for p, truth in TRUE.items():
        assert abs(ident.estimate[p] / truth - 1.0) < 2e-3, (p, ident.estimate[p])
    assert any("stay correlated" in c for c in ident.caveats), ident.caveats
    assert "warning: the residuals stay correlated" in ident.table()


def test_the_symmetric_record_carries_no_caveat(coloured):
    assert not coloured.caveats  # its residual decorrelates within a quarter of the record
