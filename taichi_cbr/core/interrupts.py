"""Ctrl-C (and SIGTERM) that no library may swallow.

A KeyboardInterrupt raised while Taichi starts (``import taichi``, ``ti.init``) can be lost:
measured on 2 cores, a SIGINT 1.05 s after ``taichi-cbr run`` started let the run finish with
exit status 0, where one at 1.0 or 1.1 s stopped it. The command line installs
:func:`install`, which counts every SIGINT before it raises KeyboardInterrupt; the places
after such library calls call :func:`raise_if_swallowed`, which raises KeyboardInterrupt again
when a SIGINT arrived and no KeyboardInterrupt got through to the command line.

SIGTERM (``kill``, a batch system's stop) raises :class:`Terminated`, a KeyboardInterrupt, so
that it takes the Ctrl-C path: the pool's workers are stopped and what is finished is kept,
where the default action would end the command and leave its workers running.
"""

from __future__ import annotations

import signal

_STATE = {"installed": False, "received": 0, "delivered": 0}


class Terminated(KeyboardInterrupt):
    """A SIGTERM, handled as a Ctrl-C."""


def _on_sigint(signum, frame):
    _STATE["received"] += 1
    raise KeyboardInterrupt


def _on_sigterm(signum, frame):
    _STATE["received"] += 1
    raise Terminated


def install() -> None:
    """Count SIGINTs, and raise :class:`Terminated` on SIGTERM (the main thread only; a second
    call changes nothing)."""
    if not _STATE["installed"]:
        signal.signal(signal.SIGINT, _on_sigint)
        signal.signal(signal.SIGTERM, _on_sigterm)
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
