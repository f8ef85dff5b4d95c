"""Exclusive per-component CPU timers for the bench scripts (``time.thread_time`` around chosen entry points).

A timed call's time goes to its component minus the time of the timed calls nested in it, so the components add
up to the timed part of the thread's CPU. About 1 us of overhead per timed call.

    timers = ExclusiveTimers()
    timers.patch_all([("sim", "sim_backends.daq_sim", "SimDaqSource", ("read_available",)), ...])
    ...run...
    timers.restore(); timers.totals  # {component: seconds}; timers.calls: timed calls made
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Iterable


class ExclusiveTimers:
    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self.calls = 0
        self._stack: list[list] = []  # [component, child seconds]
        self._undo: list[tuple[object, str, object]] = []

    def wrap(self, comp: str, fn: Callable) -> Callable:
        """``fn`` timed as ``comp``."""
        stack, totals, clock = self._stack, self.totals, time.thread_time

        def timed(*a, **k):
            frame = [comp, 0.0]
            stack.append(frame)
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                el = clock() - t0
                stack.pop()
                totals[comp] = totals.get(comp, 0.0) + el - frame[1]
                self.calls += 1
                if stack:
                    stack[-1][1] += el
        return timed

    def patch(self, comp: str, owner: object, name: str, inherited: bool = True) -> bool:
        """Time ``owner.name`` (a module function, a method or a property's getter). False if it has none.
        ``inherited``: for a class, look the attribute up along its MRO (else only in the class itself)."""
        if isinstance(owner, type):
            where = owner.__mro__ if inherited else (owner,)
            raw = next((k.__dict__[name] for k in where if name in k.__dict__), None)
        else:
            raw = getattr(owner, name, None)
        if raw is None:
            return False
        new = property(self.wrap(comp, raw.fget), raw.fset) if isinstance(raw, property) else self.wrap(comp, raw)
        previous = owner.__dict__.get(name, raw) if isinstance(owner, type) else raw
        setattr(owner, name, new)
        self._undo.append((owner, name, previous))
        return True

    def patch_all(self, spec: Iterable[tuple[str, str, str | None, tuple[str, ...]]], inherited: bool = True) -> None:
        """``spec``: (component, module, class name or None for module functions, attribute names)."""
        for comp, mod, cls, names in spec:
            owner = importlib.import_module(mod)
            if cls is not None:
                owner = getattr(owner, cls)
            for name in names:
                self.patch(comp, owner, name, inherited=inherited)

    def restore(self) -> None:
        """Put every patched attribute back (in reverse order)."""
        for owner, name, raw in reversed(self._undo):
            setattr(owner, name, raw)
        self._undo.clear()
