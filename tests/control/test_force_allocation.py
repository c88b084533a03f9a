"""Force allocation: force equation, level condition, pressure limits, rates."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from tumourmimic.control.force_allocation import allocate_pressures
from tumourmimic.rig import load_rig

CYL = load_rig().cylinders[0]
AA, AB = CYL.area_a_m2, CYL.area_b_m2
P0, PS = 1.0e5, 3.0e5
LEVEL, MARGIN = 1.0e5, 15e3
LO, HI = P0 + MARGIN, PS - MARGIN


def _force(pa: float, pb: float) -> float:
    return AA * pa - AB * pb - P0 * (AA - AB)


@settings(max_examples=300, deadline=None)
@given(f=st.floats(-60.0, 60.0), df=st.floats(-500.0, 500.0))
def test_equations_and_limits(f, df):
    (pa, pb, dpa, dpb), sat = allocate_pressures(f, df, AA, AB, P0, PS, LEVEL, MARGIN)
    assert LO - 1e-6 <= pa <= HI + 1e-6 and LO - 1e-6 <= pb <= HI + 1e-6
    f_max = AA * HI - AB * LO - P0 * (AA - AB)
    f_min = AA * LO - AB * HI - P0 * (AA - AB)
    if f_min < f < f_max:
        assert sat == 0
        assert math.isclose(_force(pa, pb), f, abs_tol=1e-9)
        # the rates reproduce the force rate
        assert math.isclose(AA * dpa - AB * dpb, df, abs_tol=1e-9)
        on_level = math.isclose(AA * pa + AB * pb, (AA + AB) * (P0 + LEVEL), rel_tol=1e-12)
        on_bound = any(math.isclose(v, b, abs_tol=1e-6) for v in (pa, pb) for b in (LO, HI))
        assert on_level or on_bound
    else:
        assert sat == (1 if f >= f_max else -1)
        assert (dpa, dpb) == (0.0, 0.0)


def test_zero_force_sits_on_the_level():
    (pa, pb, dpa, dpb), sat = allocate_pressures(0.0, 10.0, AA, AB, P0, PS, LEVEL, MARGIN)
    assert sat == 0
    assert math.isclose(AA * pa + AB * pb, (AA + AB) * (P0 + LEVEL))
    assert math.isclose(dpa, 10.0 / (2 * AA)) and math.isclose(dpb, -10.0 / (2 * AB))
