"""Moving wrenches between points: cross products against the report's B matrix (eq. 139)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.fsm.transforms import (
    BODY_CENTRE_M,
    TransformError,
    matrix_B,
    wrench_at_body_centre,
    wrench_at_origin,
    wrench_at_point,
)


def test_hand_case_body_centre():
    # Fy = 2 N through the origin; about the body centre r = (0, 0, 0.13): M_P = M_O - r × F,
    # r × F = (y Fz - z Fy, z Fx - x Fz, x Fy - y Fx) = (-0.13·2, 0, 0) = (-0.26, 0, 0) -> Mx_P = +0.26
    w = np.array([0, 2.0, 0, 0, 0, 0])
    np.testing.assert_allclose(wrench_at_body_centre(w), [0, 2, 0, 0.26, 0, 0], atol=1e-15)
    assert BODY_CENTRE_M == (0.0, 0.0, 0.13)


vals = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(w=st.lists(vals, min_size=6, max_size=6), p=st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_matches_B_matrix(w, p):
    w = np.array(w)
    B = matrix_B(*p)
    np.testing.assert_allclose(wrench_at_origin(w, p), B @ w, atol=1e-12)
    np.testing.assert_allclose(wrench_at_point(w, p), np.linalg.solve(B, w), atol=1e-9)


def test_time_varying_points_vectorised():
    rng = np.random.default_rng(3)
    n = 200
    w = rng.normal(size=(6, n))
    pts = rng.normal(size=(n, 3)) * 0.2
    out = wrench_at_point(w, pts)
    for k in (0, 50, n - 1):
        np.testing.assert_allclose(out[:, k], np.linalg.solve(matrix_B(*pts[k]), w[:, k]), atol=1e-12)
    np.testing.assert_allclose(wrench_at_origin(out, pts), w, atol=1e-12)
    # one wrench moved to many points
    out1 = wrench_at_point(w[:, 0], pts)
    assert out1.shape == (6, n)
    np.testing.assert_allclose(out1[:, 7], np.linalg.solve(matrix_B(*pts[7]), w[:, 0]), atol=1e-12)


def test_shape_errors():
    with pytest.raises(TransformError, match="6 components"):
        wrench_at_point(np.zeros(5), (0, 0, 0))
    with pytest.raises(TransformError, match="points has 3 rows but the wrench has 4 samples"):
        wrench_at_point(np.zeros((6, 4)), np.zeros((3, 3)))
    with pytest.raises(TransformError, match=r"\(x, y, z\)"):
        wrench_at_point(np.zeros(6), (0, 0))
