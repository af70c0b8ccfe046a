"""Property-based tests of QP validation and of our residuals (hypothesis).

Random valid QPs are accepted and their optima certified; a random corruption of one
field is refused with an error naming that field; a point with a non-finite or complex
entry is never certified.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nmpc_vpc as nv
from nmpc_vpc.testing import random_qp

FIELDS = ("P", "q", "G", "h", "A", "b", "lb", "ub")
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

qps = st.builds(
    lambda seed, n, m, p, frac, bounds: random_qp(seed, n=n, m_ineq=m, m_eq=min(p, n - 1),
                                                  infinite_fraction=frac, bounds=bounds),
    st.integers(0, 2**31 - 1), st.integers(1, 8), st.integers(0, 10), st.integers(0, 2),
    st.sampled_from([0.0, 0.3]), st.booleans())


def _fields(qp: nv.QP) -> dict:
    return {f: getattr(qp, f) for f in FIELDS}


@SETTINGS
@given(qps)
def test_valid_qps_are_accepted_and_their_optima_certified(qp):
    again = nv.QP(**_fields(qp))
    assert again.structure() == qp.structure()
    res = nv.solve(qp, "daqp", tol=1e-8)
    assert res.success, res
    r = qp.residuals(res.x, res.y, res.z, res.z_box)
    assert all(v >= 0 for v in r) and r.meets(1e-8)
    assert qp.residuals_reference(res.x, res.y, res.z, res.z_box).meets(1e-8)


CORRUPTIONS = ("nan", "shape", "complex", "text")


@SETTINGS
@given(qps, st.sampled_from(FIELDS), st.sampled_from(CORRUPTIONS), st.data())
def test_a_corrupted_field_is_refused_by_name(qp, field, corruption, data):
    fields = _fields(qp)
    value = fields[field]
    if value is None:  # an absent block: corrupt the one that exists instead
        field = "q"
        value = fields["q"]
    value = np.array(value, dtype=float)
    if corruption == "nan":
        index = tuple(data.draw(st.integers(0, s - 1)) for s in value.shape)
        value[index] = np.nan
    elif corruption == "shape":
        value = value[..., :-1] if value.shape[-1] > 1 else np.concatenate([value] * 2,
                                                                          axis=-1)
    elif corruption == "complex":
        value = value + 1j
    else:
        value = "abc"
    fields[field] = value
    partner = {"G": "h", "h": "G", "A": "b", "b": "A"}.get(field)
    with pytest.raises(nv.QPValidationError) as err:
        nv.QP(**fields)
    # q sets the number of variables: a q of another length is reported on the first
    # field that then disagrees with it (its message names q as well).
    resized_q = field == "q" and corruption == "shape"
    assert err.value.field in (field, partner) or resized_q, (field, corruption, err.value)
    assert f"QP.{err.value.field}" in str(err.value)


@SETTINGS
@given(qps, st.sampled_from(("x", "z", "z_box", "y")),
       st.sampled_from((np.nan, np.inf, -np.inf, 1j)), st.data())
def test_a_non_finite_or_complex_point_is_never_certified(qp, which, bad, data):
    res = nv.solve(qp, "daqp", tol=1e-8)
    point = {"x": res.x, "y": res.y, "z": res.z, "z_box": res.z_box}
    vec = point[which]
    if vec is None:
        which, vec = "x", point["x"]
    vec = np.array(vec, dtype=complex if isinstance(bad, complex) else float)
    vec[data.draw(st.integers(0, vec.size - 1))] += bad
    point[which] = vec
    r = qp.residuals(**point)
    assert not r.meets(1e-6), (which, bad, r)
    assert not qp.residuals_reference(**point).meets(1e-6)


@SETTINGS
@given(qps)
def test_lower_above_upper_names_the_bound(qp):
    if qp.lb is None or not np.isfinite(qp.lb).any():
        return
    i = int(np.flatnonzero(np.isfinite(qp.lb))[0])
    fields = _fields(qp)
    ub = np.array(fields["ub"], dtype=float)
    ub[i] = qp.lb[i] - 1.0
    fields["ub"] = ub
    with pytest.raises(nv.BoundsOrderError) as err:
        nv.QP(**fields)
    assert err.value.field == "lb" and err.value.index == (i,)
