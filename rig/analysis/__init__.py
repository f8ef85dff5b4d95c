"""Analysis of run recordings: aerodynamic loads (``rig analyze``, :mod:`rig.analysis.loads`) on top of the
shared recording loader :mod:`rig.analysis.run_data`. (Residual tracing lives in ``rig.analysis.trace``.)"""
