"""The CBR of a material from parallel specimens, as the standards combine them.

Rule followed (JTG E40-2007 *Test Methods of Soils for Highway Engineering*, T0134 承载比试验,
"精度要求" and "报告"; kept in JTG 3430-2020): three parallel specimens are tested. With the
coefficient of variation of their CBR values C_v = s / mean (s the sample standard deviation)

* C_v > 12 %: the value farthest from the mean is dropped and the other two are averaged;
* C_v <= 12 % and the specimens' dry densities within 0.03 g/cm^3 of each other: the mean of
  the three;
* C_v <= 12 % but the dry densities apart by more than 0.03 g/cm^3: the specimen farthest from
  the mean dry density is dropped and the other two are averaged.

The report gives a CBR below 100 % to 5 % and one above 100 % to 10 % (read here as: rounded to
the nearest multiple of 5 or of 10 percentage points; the mean itself is kept to 0.1 %).
GB/T 50123-2019 also asks for three parallel specimens; its text was not at hand to check its
wording of the rule, so the highway code's rule is what is applied and named.

ASTM D1883 reports each specimen's CBR: with ``standard="astm-d1883"`` the specimens and their
mean and C_v are given, nothing is dropped and nothing is rounded.

Pure numpy, no Taichi: the arithmetic of the standard, on numbers the runs computed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

CV_LIMIT = 0.12                 # coefficient of variation above which one specimen is dropped
DRY_DENSITY_LIMIT_G_CM3 = 0.03  # the parallel specimens' dry densities must agree within this
PARALLEL_FORMAT = "taichi_cbr.parallel_specimens/1"  # the result.json of parallel specimens
RULE_SOURCE = "JTG E40-2007 T0134 (precision and report; kept in JTG 3430-2020)"


@dataclass(frozen=True)
class ParallelSpecimens:
    """The combined result of parallel specimens (every CBR in %, densities in g/cm^3).

    cbr_percent: each specimen's CBR. dry_density_g_cm3: each specimen's dry density (None where
    unknown). mean_all_percent / cv_all: the mean and the coefficient of variation of all of
    them. rule: which case of the rule applied ("mean of 3", "C_v > 12 %: ...", ...).
    dropped: the index of the dropped specimen or None. cbr_mean_percent: the mean the rule
    gives. reported_percent: that mean rounded as the report asks (None for ASTM D1883).
    density_spread_g_cm3: the largest minus the smallest dry density.
    """

    standard: str
    cbr_percent: tuple
    dry_density_g_cm3: tuple
    mean_all_percent: float
    cv_all: float
    density_spread_g_cm3: float | None
    rule: str
    dropped: int | None
    cbr_mean_percent: float
    reported_percent: float | None
    notes: tuple = field(default_factory=tuple)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["rule_source"] = RULE_SOURCE if self.standard == "gbt50123" else "ASTM D1883: each specimen reported"
        return d


def coefficient_of_variation(values) -> float:
    """C_v = s / mean with s the sample standard deviation (n - 1); 0 for a single value."""
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return 0.0
    mean = float(v.mean())
    return float(v.std(ddof=1) / mean) if mean != 0.0 else float("inf")


def report_rounding(cbr_percent: float) -> float:
    """The report's CBR: below 100 % to the nearest 5 %, from 100 % on to the nearest 10 %; a tie
    goes to the even multiple, as GB/T 8170's rounding rule has it (105 % -> 100 %, 115 % -> 120 %)."""
    step = 5.0 if cbr_percent < 100.0 else 10.0
    return float(np.round(cbr_percent / step) * step)


def _farthest(values) -> int:
    v = np.asarray(values, dtype=np.float64)
    return int(np.argmax(np.abs(v - v.mean())))


def combine(cbr_percent, dry_density_g_cm3=None, standard: str = "gbt50123") -> ParallelSpecimens:
    """Combine the CBR values of parallel specimens by the rule of the module docstring.

    ``standard``: "gbt50123" (the rule and the rounding) or "astm-d1883" (each specimen, their
    mean, nothing dropped). The rule is for three specimens; with two, their mean is given with
    a note; one specimen is its own result (a screening, not a test).
    """
    cbr = [float(c) for c in cbr_percent]
    if not cbr or not all(np.isfinite(cbr)):
        raise ValueError(f"cbr_percent must be finite numbers, got {cbr_percent!r}")
    if standard not in ("gbt50123", "astm-d1883"):
        raise ValueError(f"standard must be gbt50123 or astm-d1883, got {standard!r}")
    dens = tuple(None if d is None else float(d) for d in (dry_density_g_cm3 or [None] * len(cbr)))
    if len(dens) != len(cbr):
        raise ValueError(f"{len(cbr)} CBR values but {len(dens)} dry densities")
    known = [d for d in dens if d is not None]
    spread = float(max(known) - min(known)) if len(known) == len(cbr) and len(cbr) > 1 else None
    mean_all, cv = float(np.mean(cbr)), coefficient_of_variation(cbr)
    notes = []
    dropped = None
    if standard == "astm-d1883" or len(cbr) == 1:
        rule = "each specimen reported; their mean" if len(cbr) > 1 else "one specimen: a screening, not a test"
    elif len(cbr) != 3:
        rule = f"mean of {len(cbr)} (the rule is written for 3 parallel specimens)"
        notes.append(f"{len(cbr)} specimens: the standard's rule is for three; their mean is given")
    elif cv > CV_LIMIT:
        dropped = _farthest(cbr)
        rule = f"C_v {100 * cv:.1f} % > 12 %: specimen {dropped + 1} (farthest from the mean) dropped, mean of the other two"
    elif spread is not None and spread > DRY_DENSITY_LIMIT_G_CM3:
        dropped = _farthest(known)
        rule = (f"dry densities {spread:.3f} g/cm3 apart (> 0.03): specimen {dropped + 1} (farthest from the mean "
                f"dry density) dropped, mean of the other two")
    else:
        rule = f"C_v {100 * cv:.1f} % <= 12 %" + ("" if spread is None else
                                                    f", dry densities within {spread:.3f} g/cm3") + ": mean of 3"
        if spread is None:
            notes.append("dry densities unknown: their agreement within 0.03 g/cm3 was not checked")
    kept = [c for k, c in enumerate(cbr) if k != dropped]
    mean = float(np.mean(kept))
    reported = report_rounding(mean) if standard == "gbt50123" else None
    return ParallelSpecimens(standard, tuple(cbr), dens, mean_all, cv, spread, rule, dropped, mean, reported,
                             tuple(notes))


def summary_lines(result: ParallelSpecimens) -> list[str]:
    """The terminal's lines for the combined result."""
    lines = [f"  mean of {len(result.cbr_percent)}: {result.mean_all_percent:.1f} %, "
             f"C_v {100 * result.cv_all:.1f} %"
             + ("" if result.density_spread_g_cm3 is None
                else f", dry densities within {result.density_spread_g_cm3:.3f} g/cm3"),
             f"  rule: {result.rule}"]
    if result.reported_percent is not None:
        lines.append(f"  CBR of the material: {result.cbr_mean_percent:.1f} %, reported as "
                     f"{result.reported_percent:.0f} % ({RULE_SOURCE})")
    else:
        lines.append(f"  CBR: {', '.join(f'{c:.1f} %' for c in result.cbr_percent)} (ASTM D1883: each specimen; "
                     f"mean {result.cbr_mean_percent:.1f} %)")
    lines += [f"  note: {n}" for n in result.notes]
    return lines
