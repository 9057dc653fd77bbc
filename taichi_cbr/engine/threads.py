"""How many CPU threads step a model: fixed, or chosen launch by launch from measured throughput.

The team stepping kernel (:meth:`~taichi_cbr.engine.state.DemState.step_team`) meets at spin
barriers twice a step. On a quiet machine a team of two is about 1.9x faster than one thread;
on a busy one a member whose partner has been descheduled spins until the partner runs again,
and the team can be several times slower than one thread. Taichi kernels cannot yield the CPU,
so the remedy is on the host: with ``threads`` left automatic, :class:`TeamChooser` times every
launch, keeps the recent cost per step of each team size, runs the cheaper one (switching when
the other costs less than 90 % of it, with launches that grow again from 10 steps after a
switch, so that a wrong switch costs little), and probes the other with a short launch now and then (after 1 s, the wait doubling after every probe that
loses, up to a minute), so that it goes back to the team when the machine is quiet again. Results do not depend on the team size (bit for bit), so neither the choice nor
the probes change a trajectory.
"""

from __future__ import annotations

import collections
import os
import time

PROBE_STEPS = 10  # length of a probe launch, and of the first launch of each size [steps]
LAUNCH_STEPS = 500  # longest launch while choosing [steps]: a wrong choice costs at most this
PROBE_INTERVAL_S = 1.0  # wall time before the first probe of the other size, and after a switch [s]
MAX_PROBE_INTERVAL_S = 60.0  # a probe that loses doubles the wait before the next, up to this [s]
HISTORY = 3  # launches whose median cost per step is compared
SWITCH_MARGIN = 0.9  # the other size must cost less than this fraction of the current one
CONFIRMING_PROBES = 2  # probes in a row the other size must win before a switch


def free_cores(usable: int) -> int:
    """Cores not busy with other work now: usable cores minus the 1-minute load average (at least 1)."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        return usable
    return max(1, min(usable, int(round(usable - load))))


class TeamChooser:
    """Team size of each stepping launch (see the module docstring).

    ``max_team``: the most threads a team may have; ``fixed``: a team size given by the user
    (no measuring); otherwise sizes 1 and ``max_team`` compete on their measured cost per step.
    """

    def __init__(self, max_team: int, fixed: int | None = None):
        self.max_team = max(1, int(max_team))
        self.fixed = None if fixed is None else max(1, min(int(fixed), self.max_team))
        self.costs = {t: collections.deque(maxlen=HISTORY) for t in {1, self.max_team}}
        self.current = self.max_team if free_cores(self.max_team) >= self.max_team else 1
        self._last_probe = time.perf_counter()
        self._interval = PROBE_INTERVAL_S
        self._launch = PROBE_STEPS  # launches grow from this after a switch, doubling to LAUNCH_STEPS
        self._probing = False
        self._wins = 0  # probes in a row that found the other size cheaper
        self.switches = 0
        self.probes = 0

    @property
    def automatic(self) -> bool:
        return self.fixed is None and self.max_team > 1

    def choose(self) -> tuple[int, int | None]:
        """``(team size, most steps of this launch or None for no limit)``."""
        if self.fixed is not None:
            return self.fixed, None
        if self.max_team == 1:
            return 1, None
        other = 1 if self.current != 1 else self.max_team
        now = time.perf_counter()
        if not self.costs[self.current]:  # measure the current size first, briefly
            return self.current, PROBE_STEPS
        if not self.costs[other] or self._wins or now - self._last_probe >= self._interval:
            if not self._wins:
                self.costs[other].clear()  # what it cost a while ago says little about now
            self._probing = True
            self._last_probe = now
            self.probes += 1
            return other, PROBE_STEPS
        self._probing = False
        steps = self._launch
        self._launch = min(2 * self._launch, LAUNCH_STEPS)
        return self.current, steps

    def record(self, team: int, steps: int, seconds: float) -> None:
        """A launch of ``team`` threads ran ``steps`` steps in ``seconds`` of wall time."""
        if not self.automatic or steps <= 0 or team not in self.costs:
            return
        self.costs[team].append(seconds / steps)
        other = 1 if self.current != 1 else self.max_team
        cheaper = bool(self.costs[other]) and bool(self.costs[self.current]) and \
            _median(self.costs[other]) < SWITCH_MARGIN * _median(self.costs[self.current])
        if self._probing:
            self._wins = self._wins + 1 if cheaper else 0
            if not cheaper:  # the probe lost: probe less often while the machine stays so
                self._interval = min(2.0 * self._interval, MAX_PROBE_INTERVAL_S)
        just_switched = self.switches > 0 and self._launch < LAUNCH_STEPS and not self._probing
        if just_switched and self.costs[other]:  # judged on its latest launch alone
            cheaper = _median(self.costs[other]) < SWITCH_MARGIN * self.costs[self.current][-1]
        if cheaper and (self._wins >= CONFIRMING_PROBES or just_switched):
            # a size that lost its lead right after a switch is left at once; a probe must win
            # CONFIRMING_PROBES times in a row (one lucky short launch does not switch)
            self.current = other
            self.switches += 1
            self._wins = 0
            self._interval = PROBE_INTERVAL_S
            self._launch = PROBE_STEPS  # a wrong switch costs little: launches grow again
        self._probing = False

    def summary(self) -> dict:
        """What was chosen and measured (for benchmark output)."""
        return {"threads": "auto" if self.fixed is None else self.fixed,
                "current_team": self.fixed if self.fixed is not None else self.current,
                "switches": self.switches, "probes": self.probes,
                "cost_per_step_s": {t: (_median(c) if c else None) for t, c in self.costs.items()}}


def _median(values) -> float:
    s = sorted(values)
    return s[len(s) // 2]
