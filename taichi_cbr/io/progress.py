"""Progress display for long stages: a tqdm bar with the stage and the simulated time."""

from __future__ import annotations

import sys


class Progress:
    """``with Progress(enabled) as p: p.stage("layer 1 · gravity", total_s); p.advance(t)``."""

    def __init__(self, enabled: bool = True, stream=None):
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self._bar = None

    def stage(self, name: str, total_s: float | None = None) -> None:
        self.close()
        if not self.enabled:
            return
        from tqdm import tqdm

        self._bar = tqdm(total=total_s, desc=name, unit="s sim", file=self.stream, leave=True,
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.4f}/{total:.4f} s simulated "
                                    "[{elapsed}<{remaining}]{postfix}" if total_s else
                         "{desc}: {n:.4f} s simulated [{elapsed}]{postfix}", dynamic_ncols=True, mininterval=0.5)
        self._last = 0.0

    def advance_to(self, sim_time_in_stage_s: float, **postfix) -> None:
        if self._bar is None:
            return
        if self._bar.total:  # a stage may run a step past its planned time: the bar stops at its end
            sim_time_in_stage_s = min(sim_time_in_stage_s, float(self._bar.total))
        self._bar.update(max(sim_time_in_stage_s - self._last, 0.0))
        self._last = max(self._last, sim_time_in_stage_s)
        if postfix:
            self._bar.set_postfix(postfix, refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
