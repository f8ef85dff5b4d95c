"""Residual tracing: find the effect the nominal model lacks, add it, report the error before and after.

* :func:`rig.analysis.trace.axis.trace_axis` -- one-axis datasets (``inertia * a = G * input``; issue 6 §3).
* :func:`rig.analysis.trace.runs.trace_runs` -- rig runs: motor currents vs inverse dynamics of the measured
  crank motion, FSM wrench vs model wrench (issue 6 §2).

Both go through :func:`rig.analysis.trace.engine.trace_residual`: candidate library (``library``), greedy
grouped forward selection / STLSQ (``select``), bounded physical refit with CIs (``refit``), decision on held-out
blocks with information criteria on an effective sample size and whiteness tests (``decide``).
See docs/residual_tracing.md.
"""

from rig.analysis.trace.engine import TraceResult, trace_residual

__all__ = ["TraceResult", "trace_residual"]
