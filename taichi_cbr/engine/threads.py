"""How many CPU threads step a model: fixed, or chosen launch by launch from the free cores and the measured cost.

The team stepping kernel (:meth:`~taichi_cbr.engine.state.DemState.step_team`) meets at spin
barriers twice a step. On a quiet machine a team of two is about 1.9x faster than one thread;
on a busy one a member whose partner has been descheduled spins until the partner runs again,
and the team can be several times slower than one thread. Taichi kernels cannot yield the CPU,
so the remedy is on the host, between launches. With ``threads`` left automatic,
:class:`TeamChooser` runs either one thread or the whole team (``max_team`` threads) and decides
from two measurements:

* **the cores other processes use** (:class:`OtherLoad`): every :data:`WINDOW_S` it reads the busy
  time of this process's cores from ``/proc/stat`` and subtracts this process's own CPU time.
  Other processes using more than :data:`BUSY_CORES` of them: one thread; less than
  :data:`QUIET_CORES`: the team (in between: no change). This follows a load that comes and goes
  within seconds, and it is the same whichever size runs (a short timed probe of the team, which
  must wake a sleeping thread, is not).
* **the cost per step of each size** (the median of the last :data:`HISTORY` launches of that
  size; the first launch after a change of size, which also wakes the threads or loads the
  kernel, is not counted): if the team costs more than one thread did, it is left for one thread
  although the cores look free (another cause, e.g. a CPU quota), and tried again after
  :data:`RETRY_S`, the wait doubling each time it loses, up to :data:`MAX_RETRY_S`.

Inside a launch the barriers still spin (a Taichi kernel cannot yield the CPU), but a member
that waits more than a few milliseconds at one (``TEAM_SLOW_POLLS``) has the launch end after
the step under way; the host then reads the cores at once instead of at the end of the window,
so a load that arrives mid-launch costs a step or two, not a window.

Where ``/proc/stat`` cannot be read the cost alone decides (one thread is timed for a window
after the team's first window). Launches grow from
:data:`FIRST_LAUNCH_STEPS` after a change to at most :data:`WINDOW_S` of stepping. Results do not
depend on the team size (bit for bit), so the choice never changes a trajectory.
"""

from __future__ import annotations

import collections
import os
import statistics
import time

WINDOW_S = 0.5  # how often the other processes' use of the cores is read; longest launch [s]
BUSY_CORES = 0.5  # other processes using more of this process's cores than this: one thread [cores]
QUIET_CORES = 0.25  # ... less than this: the team [cores]
FIRST_LAUNCH_STEPS = 10  # the first launch after a change of size [steps]; launches then double
MAX_LAUNCH_STEPS = 5000  # longest launch while choosing [steps]
HISTORY = 3  # launches whose median cost per step is compared
SLOWER_MARGIN = 1.0  # the team is left when it costs more than this times one thread's cost
RETRY_S = 2.0  # wait before the team is tried again after it lost on cost [s]
MAX_RETRY_S = 60.0  # the wait doubles after every loss, up to this [s]
FIRST_SAMPLE_S = 0.1  # how long the cores are watched before the first launch [s]
MIN_READ_S = 0.05  # after a launch ended by a long wait, the cores are read once this much has passed [s]


class OtherLoad:
    """Cores of this process's CPU set used by other processes, over the time since the last read.

    ``/proc/stat`` gives the busy jiffies of each CPU (user, nice, system, irq, softirq, steal);
    this process's own CPU time (all its threads, ``time.process_time``) is subtracted. ``None``
    where ``/proc/stat`` cannot be read.

    ``read``: instead of ``/proc/stat``, a function returning (wall time [s], busy core-seconds of
    the CPU set, this process's CPU time [s]), or None where it cannot tell.
    """

    def __init__(self, read=None):
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        self._cpus = {f"cpu{c}" for c in cpus} if cpus else None
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self._read = self._read_proc_stat if read is None else read
        self._last = self._read()

    def _read_proc_stat(self):
        try:
            busy = 0
            with open("/proc/stat") as fh:
                for line in fh:
                    name, *fields = line.split()
                    if not name.startswith("cpu") or name == "cpu":
                        continue
                    if self._cpus is not None and name not in self._cpus:
                        continue
                    v = [int(x) for x in fields[:8]]
                    # not idle (3) nor iowait (4); steal (7), a virtual machine's host running
                    # something else, deschedules a team member just as another process does
                    busy += v[0] + v[1] + v[2] + v[5] + v[6] + v[7]
            return time.perf_counter(), busy / self._hz, time.process_time()
        except (OSError, ValueError, IndexError):
            return None

    def cores(self) -> float | None:
        """Other processes' use [cores] since the last call (or since this object was made)."""
        now = self._read()
        if now is None or self._last is None:
            self._last = now
            return None
        (t0, busy0, own0), (t1, busy1, own1) = self._last, now
        self._last = now
        if t1 - t0 <= 0:
            return None
        return max(0.0, (busy1 - busy0) - (own1 - own0)) / (t1 - t0)


class TeamChooser:
    """Team size of each stepping launch (see the module docstring).

    ``max_team``: the most threads a team may have; ``fixed``: a team size given by the user
    (no measuring); otherwise one thread and ``max_team`` threads are chosen between.
    """

    def __init__(self, max_team: int, fixed: int | None = None):
        self.max_team = max(1, int(max_team))
        self.fixed = None if fixed is None else max(1, min(int(fixed), self.max_team))
        self.costs = {t: collections.deque(maxlen=HISTORY) for t in {1, self.max_team}}
        self.current: int | None = None  # chosen at the first launch (the cores are watched then)
        self._load: OtherLoad | None = None
        self._window_start = 0.0
        self._warm = False  # the current size has had its first launch since the last change
        self._launch = FIRST_LAUNCH_STEPS
        self._team_barred_until = 0.0  # the team lost on cost: not before this time [perf_counter]
        self._retry = RETRY_S
        self.other_cores: float | None = None  # the latest reading
        self.switches = 0
        self.cost_fallbacks = 0
        self.long_waits = 0  # team launches ended early by a long wait at a barrier

    @property
    def retry_s(self) -> float:
        """How long a team that lost on cost waits before it is tried again [s] (doubles at each loss)."""
        return self._retry

    @property
    def automatic(self) -> bool:
        return self.fixed is None and self.max_team > 1

    def choose(self) -> tuple[int, int | None]:
        """``(team size, most steps of this launch or None for no limit)``."""
        if self.fixed is not None:
            return self.fixed, None
        if self.max_team == 1:
            return 1, None
        if self.current is None:
            self._load = OtherLoad()
            time.sleep(FIRST_SAMPLE_S)
            self.other_cores = self._load.cores()
            self.current = 1 if self._busy(self.other_cores) else self.max_team
            self._window_start = time.perf_counter()
        steps = self._launch
        cost = self.costs[self.current]
        if cost:  # launches of about a window at most, so that a change of load is seen in time
            steps = min(steps, max(FIRST_LAUNCH_STEPS, int(WINDOW_S / max(_median(cost), 1e-9))))
        self._launch = min(2 * self._launch, MAX_LAUNCH_STEPS)
        return self.current, steps

    def _busy(self, others: float | None) -> bool:
        return others is not None and others > BUSY_CORES

    def record(self, team: int, steps: int, seconds: float, waited: bool = False) -> None:
        """A launch of ``team`` threads ran ``steps`` steps in ``seconds`` of wall time;
        ``waited``: it ended early because a member waited long at a barrier (the cores are read
        at once instead of at the end of the window)."""
        if not self.automatic or steps <= 0 or team not in self.costs or team != self.current:
            return
        if self._warm:
            self.costs[team].append(seconds / steps)
        self._warm = True
        now = time.perf_counter()
        if waited:
            self.long_waits += 1
        if now - self._window_start < WINDOW_S and not (waited and now - self._window_start >= MIN_READ_S):
            return
        self._window_start = now
        self.other_cores = self._load.cores() if self._load is not None else None
        others = self.other_cores
        one, team_cost = self.costs[1], self.costs[self.max_team]
        if self.current == self.max_team:
            if self._busy(others):
                self._switch(1)
            elif others is None and not one:  # no reading of the cores: measure one thread once
                self._team_barred_until = now + WINDOW_S
                self._switch(1)
            elif len(team_cost) >= HISTORY and one and _median(team_cost) > SLOWER_MARGIN * _median(one):
                self.cost_fallbacks += 1  # the cores look free but the team is slower: not for a while
                self._team_barred_until = now + self._retry
                self._retry = min(2.0 * self._retry, MAX_RETRY_S)
                self._switch(1)
        elif now >= self._team_barred_until and (others is None or others < QUIET_CORES):
            if others is None and not self._team_barred_until:
                return  # no reading of the cores and no reason to try the team again
            self._switch(self.max_team)

    def _switch(self, team: int) -> None:
        self.current = team
        self.switches += 1
        self.costs[team].clear()  # what it cost a while ago says little about now
        self._warm = False
        self._launch = FIRST_LAUNCH_STEPS

    def summary(self) -> dict:
        """What was chosen and measured (for benchmark output)."""
        return {"threads": "auto" if self.fixed is None else self.fixed,
                "current_team": self.fixed if self.fixed is not None else self.current,
                "switches": self.switches, "cost_fallbacks": self.cost_fallbacks, "long_waits": self.long_waits,
                "other_cores": None if self.other_cores is None else round(self.other_cores, 2),
                "cost_per_step_s": {t: (_median(c) if c else None) for t, c in self.costs.items()}}


def _median(values) -> float:
    return statistics.median(values)
