"""Forward selection of the residual tracer when no candidate helps.

Found on a recording of the sensor-gain hidden effect after session 3's serial timing changes: once the real
effect was chosen, every remaining candidate made the held-out error worse, the tie band around the best one
went negative and the selection crashed on an empty list (``min() arg is an empty sequence``)."""

import numpy as np

from rig.analysis.trace.engine import trace_residual
from rig.analysis.trace.library import Candidate
from rig.analysis.trace.select import fold_ids


def _noise_candidates(rng, n: int, count: int) -> list[Candidate]:
    # free-sign columns of fresh noise: fitted on the training blocks they only add variance on the held-out ones
    return [Candidate(f"noise_{j}", "x", rng.standard_normal((n, 3)), ("a", "b", "c"), (-np.inf,) * 3,
                      (np.inf,) * 3) for j in range(count)]


def test_no_candidate_helps_nothing_is_chosen():
    rng = np.random.default_rng(1)
    n = 600
    y = rng.standard_normal(n)
    folds = fold_ids([n], 5)
    res = trace_residual(y, None, [], _noise_candidates(rng, n, 4), np.ones(n, bool), folds)
    assert res.chosen == []
    # the one step that was tried reports a loss, which is why it was refused
    assert all(r["cv_gain_pct"] < 0 for r in res.ranking)


def test_the_real_effect_is_chosen_then_the_selection_stops():
    rng = np.random.default_rng(2)
    n = 600
    t = np.linspace(0.0, 1.0, n)
    real = np.sin(2 * np.pi * 3 * t)
    y = 0.8 * real + 0.05 * rng.standard_normal(n)
    folds = fold_ids([n], 5)
    cands = [Candidate("real", "x", real, ("g",), (-np.inf,), (np.inf,))] + _noise_candidates(rng, n, 4)
    res = trace_residual(y, None, [], cands, np.ones(n, bool), folds)
    assert [c.name for c in res.chosen] == ["real"]
    assert abs(res.effects[0]["parameters"]["g"] - 0.8) < 0.02
