"""Ctrl-C that no library may swallow.

A KeyboardInterrupt raised while Taichi starts (``import taichi``, ``ti.init``) can be lost:
measured on 2 cores, a SIGINT 1.05 s after ``taichi-cbr run`` started let the run finish with
exit status 0, where one at 1.0 or 1.1 s stopped it. The command line installs
:func:`install`, which counts every SIGINT before it raises KeyboardInterrupt; the places
after such library calls call :func:`raise_if_swallowed`, which raises KeyboardInterrupt again
when a SIGINT arrived and no KeyboardInterrupt got through to the command line.
"""

from __future__ import annotations

import signal

_STATE = {"installed": False, "received": 0, "delivered": 0}


def _on_sigint(signum, frame):
    _STATE["received"] += 1
    raise KeyboardInterrupt


def install() -> None:
    """Count SIGINTs (the main thread only; a second call changes nothing)."""
    if not _STATE["installed"]:
        signal.signal(signal.SIGINT, _on_sigint)
        _STATE["installed"] = True


def delivered() -> None:
    """The command line caught the KeyboardInterrupt: nothing was swallowed."""
    _STATE["delivered"] = _STATE["received"]


def raise_if_swallowed() -> None:
    """Raise KeyboardInterrupt if a SIGINT arrived since the last delivery and the
    KeyboardInterrupt it raised was caught by a library."""
    if _STATE["received"] > _STATE["delivered"]:
        _STATE["delivered"] = _STATE["received"]
        raise KeyboardInterrupt
