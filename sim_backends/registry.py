"""Names of in-process simulated drives, so ``elmosim://NAME`` opens one with ``serial.serial_for_url``."""

from __future__ import annotations

import itertools
import threading

from sim_backends.wire import WireLink

SCHEME = "elmosim"
_links: dict[str, WireLink] = {}
_lock = threading.Lock()
_counter = itertools.count(1)


def register(link: WireLink, name: str | None = None) -> str:
    """Make ``link`` reachable as ``elmosim://name``; returns the URL. A free name is made if none is given."""
    with _lock:
        if name is None:
            name = f"sim{next(_counter)}"
        if name in _links and _links[name] is not link:
            raise ValueError(f"a simulated drive named {name!r} is already registered; pick another name")
        _links[name] = link
    return f"{SCHEME}://{name}"


def unregister(name_or_url: str) -> None:
    name = name_or_url.split("://", 1)[-1]
    with _lock:
        _links.pop(name, None)


def lookup(name: str) -> WireLink:
    with _lock:
        link = _links.get(name)
    if link is None:
        known = ", ".join(sorted(_links)) or "none"
        raise KeyError(f"no simulated drive named {name!r} (registered: {known}); start the simulated rig first")
    return link
