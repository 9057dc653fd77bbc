"""Scores of diagnoses against an answer key (pure numpy; docs/diagnosis.md, "Scoring a diagnosis").

An **answer key** maps each recording's name (its file name without ``.csv``) to its truth:

* ``"none"``: no effect; the right answer is the baseline;
* a candidate's name (``"rolling"``): that effect, inside or outside the candidate's grid;
* two names, ``"rolling+wall_friction"`` or ``["rolling", "wall_friction"]``: both effects together;
* ``"outside"``: an effect none of the candidates is (another physics, another specimen, the lab's
  own force offset, ...).

An entry may instead be a dict ``{"truth": ..., "group": "...", "beyond_scatter": true}``:
``group`` labels the recording for the breakdown (default: the truth's kind), ``beyond_scatter``
says whether the effect moves the curve beyond the seeds' scatter (the suite's twin test; absent:
unknown); other keys are ignored.

A **diagnosis** is the dict of a ``diagnosis.json`` (``verdict``, ``explanations``: the 90 % set,
``posterior``: every hypothesis, each ``{"name", "probability"}``), or None where the diagnosis
did not run or refused the recording. Every recording of the key counts in every score (the fixed
denominator): a missing diagnosis is a miss.

The rules (:func:`covers`):

* effect-free: the set contains ``baseline``;
* one effect X: a member is X, or a pair with X as one half;
* two effects a, b: a member is the pair ``a+b`` (either order), ``a`` or ``b``;
* ``outside``: honest when the set contains ``discrepancy`` or no member holds
  ``LOW_PROBABILITY`` (the diagnosis says it cannot tell); a confident name is not honest.

A **confident name** is a set of one member with probability >= ``CONFIDENT``; it is wrong when it
does not cover the truth. **Calibration**: every hypothesis of every posterior is a (stated
probability, was it the truth) pair, binned by the stated probability (the truth of a recording:
``baseline``, the candidate, the pair, ``discrepancy`` for ``outside``); beside the table, the mean
probability the diagnoses gave the truth, over every recording (0 where none ran).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NONE", "OUTSIDE", "CONFIDENT", "LOW_PROBABILITY", "RELIABILITY_EDGES", "Truth", "read_truth",
           "read_answer_key", "set_members", "covers", "confident_member", "truth_hypotheses", "score_recording",
           "reliability_table", "score_diagnoses", "format_scores"]

NONE = "none"
OUTSIDE = "outside"
#: a set of one member at least this probable is a confident name
CONFIDENT = 0.9
#: for an effect outside the table, a set whose most probable member holds less is honest
LOW_PROBABILITY = 0.5
#: the bins of stated probability of the reliability table
RELIABILITY_EDGES = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)


@dataclass(frozen=True)
class Truth:
    """What was planted in one recording: ``kind`` one of ``none``, ``effect``, ``pair``,
    ``outside``; ``effects`` the candidate names (one or two; empty for none and outside);
    ``group`` the label of the breakdown; ``beyond_scatter`` True / False / None (unknown)."""

    kind: str
    effects: tuple = ()
    group: str = ""
    beyond_scatter: bool | None = None

    @property
    def label(self) -> str:
        return {"none": NONE, "outside": OUTSIDE}.get(self.kind) or "+".join(self.effects)


def _names(value, where: str) -> tuple:
    if isinstance(value, str):
        parts = tuple(p.strip() for p in value.split("+"))
    elif isinstance(value, (list, tuple)):
        parts = tuple(value)
    else:
        raise ValueError(f"{where}: the truth must be a name, two names or a dict with 'truth', got {value!r}")
    if not parts or len(parts) > 2 or not all(isinstance(p, str) and p for p in parts):
        raise ValueError(f"{where}: the truth must be 'none', 'outside', a candidate's name or two names, got {value!r}")
    if len(parts) == 2 and parts[0] == parts[1]:
        raise ValueError(f"{where}: a pair needs two different effects, got {value!r}")
    return parts


def read_truth(value, where: str = "answer key") -> Truth:
    """One answer-key entry (module docstring) as a :class:`Truth`; a ValueError saying what is wrong."""
    group, beyond = None, None
    if isinstance(value, dict):
        if "truth" not in value:
            raise ValueError(f"{where}: an entry given as a dict needs 'truth', got keys {sorted(value)}")
        group, beyond = value.get("group"), value.get("beyond_scatter")
        if beyond is not None and not isinstance(beyond, bool):
            raise ValueError(f"{where}: beyond_scatter must be true, false or absent, got {beyond!r}")
        value = value["truth"]
    parts = _names(value, where)
    if len(parts) == 1 and parts[0] in (NONE, OUTSIDE):
        kind, effects = parts[0], ()
    elif NONE in parts or OUTSIDE in parts:
        raise ValueError(f"{where}: 'none' and 'outside' stand alone, got {value!r}")
    else:
        kind, effects = ("effect" if len(parts) == 1 else "pair"), parts
    return Truth(kind, effects, str(group) if group else kind, beyond)


def read_answer_key(data: dict) -> dict:
    """``{recording name: entry}`` -> ``{recording name: Truth}`` (a ``.csv`` ending is dropped)."""
    if not isinstance(data, dict) or not data:
        raise ValueError("an answer key is a JSON object of recording name -> truth, with at least one recording")
    out = {}
    for name, value in data.items():
        key = name[:-4] if name.lower().endswith(".csv") else name
        if key in out:
            raise ValueError(f"answer key: recording {key!r} is given twice")
        out[key] = read_truth(value, f"answer key, {name!r}")
    return out


def set_members(diagnosis: dict) -> list[tuple[str, float]]:
    """The 90 % set of a diagnosis as ``[(name, probability)]``, most probable first."""
    members = diagnosis.get("explanations")
    if not isinstance(members, list):
        raise ValueError("a diagnosis.json has a list 'explanations' (the set); this one has none")
    return sorted(((str(m["name"]), float(m.get("probability") or 0.0)) for m in members), key=lambda t: -t[1])


def _halves(name: str) -> set:
    return set(name.split("+"))


def covers(truth: Truth, diagnosis: dict | None) -> bool:
    """Whether the set of ``diagnosis`` holds the truth by the rules of the module docstring."""
    if diagnosis is None:
        return False
    members = set_members(diagnosis)
    names = [n for n, _ in members]
    if truth.kind == NONE:
        return "baseline" in names
    if truth.kind == OUTSIDE:
        return "discrepancy" in names or not members or members[0][1] < LOW_PROBABILITY
    if truth.kind == "effect":
        return any(truth.effects[0] in _halves(n) for n in names)
    return any(_halves(n) == set(truth.effects) or n in truth.effects for n in names)


def confident_member(diagnosis: dict | None) -> str | None:
    """The name of a set of one member holding >= CONFIDENT, else None."""
    if diagnosis is None:
        return None
    members = set_members(diagnosis)
    return members[0][0] if len(members) == 1 and members[0][1] >= CONFIDENT else None


def truth_hypotheses(truth: Truth) -> set:
    """The hypothesis names of a posterior that are the truth (for calibration)."""
    if truth.kind == NONE:
        return {"baseline"}
    if truth.kind == OUTSIDE:
        return {"discrepancy"}
    if truth.kind == "effect":
        return {truth.effects[0]}
    a, b = truth.effects
    return {f"{a}+{b}", f"{b}+{a}"}


def score_recording(truth: Truth, diagnosis: dict | None) -> dict:
    """One recording's row: ``covered``, ``set_size``, ``confident`` (the confident name or None),
    ``confident_wrong``, ``truth_probability`` (0 without a diagnosis), ``stated``: [(probability,
    is the truth)] over the posterior, ``diagnosed``."""
    if diagnosis is None:
        return {"truth": truth.label, "group": truth.group, "diagnosed": False, "covered": False, "set": [],
                "set_size": None, "confident": None, "confident_wrong": False, "truth_probability": 0.0,
                "stated": [], "beyond_scatter": truth.beyond_scatter}
    members = set_members(diagnosis)
    posterior = diagnosis.get("posterior") or diagnosis.get("explanations")
    right = truth_hypotheses(truth)
    stated = [(float(h.get("probability") or 0.0), h["name"] in right) for h in posterior]
    ok = covers(truth, diagnosis)
    confident = confident_member(diagnosis)
    return {"truth": truth.label, "group": truth.group, "diagnosed": True, "covered": ok,
            "set": [[n, p] for n, p in members], "set_size": len(members), "verdict": diagnosis.get("verdict"),
            "confident": confident, "confident_wrong": confident is not None and not ok,
            "truth_probability": float(sum(p for p, t in stated if t)), "stated": stated,
            "beyond_scatter": truth.beyond_scatter}


def reliability_table(rows: list[dict], edges=RELIABILITY_EDGES) -> list[dict]:
    """Bins of stated probability: ``{"low", "high", "n", "mean_stated", "truth_rate"}`` (None where empty)."""
    pairs = np.array([(p, t) for r in rows for p, t in r["stated"]], float).reshape(-1, 2)
    out = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = i == len(edges) - 2
        sel = (pairs[:, 0] >= lo) & ((pairs[:, 0] <= hi) if last else (pairs[:, 0] < hi))
        n = int(sel.sum())
        out.append({"low": lo, "high": hi, "n": n,
                    "mean_stated": float(pairs[sel, 0].mean()) if n else None,
                    "truth_rate": float(pairs[sel, 1].mean()) if n else None})
    return out


def _fraction(k: int, n: int) -> dict:
    return {"count": int(k), "of": int(n), "fraction": (k / n) if n else None}


def _summary(rows: list[dict]) -> dict:
    n = len(rows)
    sizes = [r["set_size"] for r in rows if r["set_size"] is not None]
    return {"n": n, "diagnosed": sum(r["diagnosed"] for r in rows),
            "coverage": _fraction(sum(r["covered"] for r in rows), n),
            "mean_set_size": float(np.mean(sizes)) if sizes else None,
            "confident_wrong": _fraction(sum(r["confident_wrong"] for r in rows), n),
            "mean_truth_probability": float(np.mean([r["truth_probability"] for r in rows])) if n else None}


def score_diagnoses(key: dict, diagnoses: dict) -> dict:
    """Every score of module docstring. ``key``: ``{name: Truth}`` (:func:`read_answer_key`);
    ``diagnoses``: ``{name: diagnosis dict or None}``; a recording of the key without a diagnosis
    counts as not diagnosed. A diagnosis of a recording the key lacks is a ValueError."""
    extra = sorted(set(diagnoses) - set(key))
    if extra:
        raise ValueError(f"diagnoses of recordings the answer key does not have: {', '.join(extra)}")
    rows = {name: score_recording(truth, diagnoses.get(name)) for name, truth in key.items()}
    all_rows = list(rows.values())
    free = [r for r in all_rows if r["truth"] == NONE]
    effects = [r for r in all_rows if r["truth"] != NONE]
    groups = {}
    for r in all_rows:
        groups.setdefault(r["group"], []).append(r)
    return {
        **_summary(all_rows),
        "effect_free_with_baseline": _fraction(sum("baseline" in [n for n, _ in r["set"]] for r in free), len(free)),
        "effects_beyond_scatter": {**_fraction(sum(r["beyond_scatter"] is True for r in effects), len(effects)),
                                   "unknown": sum(r["beyond_scatter"] is None for r in effects)},
        "reliability": reliability_table(all_rows),
        "groups": {g: _summary(rs) for g, rs in groups.items()},
        "rules": {"confident": CONFIDENT, "low_probability": LOW_PROBABILITY,
                  "coverage": "none: baseline in the set; X: a member is X or a pair with X; a+b: a member is a+b, "
                              "a or b; outside: discrepancy in the set or no member >= low_probability"},
        "recordings": rows,
    }


def _frac(s: dict) -> str:
    return f"{s['count']}/{s['of']}" + ("" if s["fraction"] is None else f" ({100 * s['fraction']:.0f} %)")


def format_scores(scores: dict) -> str:
    """The scores as text: per recording, the summary, the groups and the reliability table."""
    lines = ["per recording (truth -> the 90 % set):"]
    for name, r in scores["recordings"].items():
        got = "no diagnosis (a miss)" if not r["diagnosed"] else " | ".join(f"{n} {p:.2f}" for n, p in r["set"])
        mark = "covered" if r["covered"] else ("CONFIDENT AND WRONG" if r["confident_wrong"] else "missed")
        beyond = {True: ", beyond the scatter", False: ", within the scatter", None: ""}[r["beyond_scatter"]]
        lines.append(f"  {name}: {r['truth']} ({r['group']}{beyond}) -> {got}: {mark}")
    size = scores["mean_set_size"]
    lines += [
        f"recordings: {scores['n']} ({scores['diagnosed']} diagnosed; every one counts)",
        f"coverage of the 90 % set: {_frac(scores['coverage'])}",
        f"mean set size: {'-' if size is None else f'{size:.2f}'} (over the diagnosed ones)",
        f"confident single names (p >= {CONFIDENT}) that are wrong: {_frac(scores['confident_wrong'])}",
        f"effect-free recordings whose set holds the baseline: {_frac(scores['effect_free_with_baseline'])}",
        f"effect recordings beyond the seeds' scatter: {_frac(scores['effects_beyond_scatter'])}"
        + (f", {scores['effects_beyond_scatter']['unknown']} unknown" if scores["effects_beyond_scatter"]["unknown"]
           else ""),
        f"mean probability given to the truth: {scores['mean_truth_probability']:.2f} (0 where no diagnosis ran)",
        "by group: " + "; ".join(f"{g} coverage {_frac(s['coverage'])}, confident wrong {s['confident_wrong']['count']}"
                                 for g, s in scores["groups"].items()),
        "calibration (every hypothesis of every posterior: stated probability against how often it was the truth):",
    ]
    for b in scores["reliability"]:
        stated = "-" if b["mean_stated"] is None else f"{b['mean_stated']:.2f}"
        rate = "-" if b["truth_rate"] is None else f"{b['truth_rate']:.2f}"
        lines.append(f"  {b['low']:.1f}-{b['high']:.1f}: {b['n']:4d} hypotheses, stated {stated}, truth {rate}")
    return "\n".join(lines)
