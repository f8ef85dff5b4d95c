"""rig.control.linalg against numpy's SVD/QR on random problems, well and badly conditioned."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control.linalg import lq_lower, lstsq_tall


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(20, 300), m=st.integers(1, 12),
       log_scale=st.floats(-6, 6), collinear=st.booleans())
def test_lstsq_tall_matches_numpy(seed, n, m, log_scale, collinear):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, m)) * np.logspace(0, log_scale, m)  # columns of very different size
    if collinear and m > 1:
        A[:, -1] = A[:, 0] * 2.0 + 1e-9 * rng.standard_normal(n)  # ill conditioned: the lstsq fallback
    y = rng.standard_normal((n, 2))
    x = lstsq_tall(A, y)
    ref = np.linalg.lstsq(A, y, rcond=None)[0]
    # the same residual (the minimiser may differ along a near-null direction)
    r, r_ref = np.linalg.norm(A @ x - y), np.linalg.norm(A @ ref - y)
    assert r <= r_ref * (1 + 1e-6) + 1e-12


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(2, 20), extra=st.integers(0, 200))
def test_lq_lower_is_lower_and_reproduces_the_gram_matrix(seed, rows, extra):
    rng = np.random.default_rng(seed)
    W = rng.standard_normal((rows, rows + 5 + extra))
    L = lq_lower(W)
    assert np.allclose(np.triu(L, 1), 0.0)
    assert np.allclose(L @ L.T, W @ W.T, rtol=1e-8, atol=1e-8 * np.abs(W @ W.T).max())
