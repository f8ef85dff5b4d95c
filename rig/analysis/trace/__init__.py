"""Residual tracing: find the effect the nominal model lacks, add it, report the error before and after.

* :func:`rig.analysis.trace.axis.trace_axis` -- one-axis datasets (``G * input = inertia * a + effects``).
* :func:`rig.analysis.trace.runs.trace_runs` -- rig runs: motor currents vs inverse dynamics of the measured
  crank motion, FSM wrench vs model wrench, servo errors vs the inverted drive law;
  :mod:`rig.analysis.trace.recordings` turns MCAP recordings into runs.

Every input goes through the processing path of :mod:`rig.analysis.signals` (zero-phase position filter at 5x the
position loop's bandwidth, central differences, parallel decimation). Both tracers share
:func:`rig.analysis.trace.engine.trace_residual`: candidate libraries (``library``, ``rig_library``,
``servo``), held-out selection from cross-product matrices (``gram``, ``select``), decisions (``decide``).
See docs/residual_tracing.md.
"""

from rig.analysis.trace.engine import TraceResult, trace_residual

__all__ = ["TraceResult", "trace_residual"]
