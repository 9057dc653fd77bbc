"""benchmarks/diagnosis_suite.py's ledger of draws: choosing never uses a scoring draw's seeds, scoring gets fresh ones."""

import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import diagnosis_suite as ds  # noqa: E402


def draw(i, purpose, draw_seed, seeds, cases=("none",)):
    return {"draw_id": f"draw-{i:04d}", "purpose": purpose, "draw_seed": draw_seed, "recording_seeds": list(seeds),
            "preset": "tiny", "specimen": "single-4.75", "cases": list(cases), "date": "d", "commit": "c"}


def test_choosing_refuses_a_scoring_draws_seeds():
    ledger = [draw(1, "scoring", 5, range(1001, 1007))]
    refusal, _ = ds.check_draw(draw(2, "choosing", 9, range(1005, 1011)), ledger)
    assert refusal and "scoring" in refusal
    refusal, _ = ds.check_draw(draw(2, "choosing", 5, range(2001, 2007)), ledger)  # the same draw seed
    assert refusal
    refusal, same = ds.check_draw(draw(2, "choosing", 9, range(2001, 2007)), ledger)
    assert refusal is None and same is None


def test_scoring_needs_fresh_seeds_and_a_rerun_is_recognised():
    ledger = [draw(1, "choosing", 5, range(1001, 1007))]
    refusal, _ = ds.check_draw(draw(2, "scoring", 6, range(1006, 1012)), ledger)
    assert refusal and "fresh" in refusal
    scoring = [draw(1, "scoring", 5, range(1001, 1007))]
    refusal, same = ds.check_draw(draw(2, "scoring", 5, range(1001, 1007)), scoring)
    assert refusal is None and same["draw_id"] == "draw-0001"  # a rerun: allowed, warned about
    refusal, same = ds.check_draw(draw(2, "choosing", 5, range(1001, 1007)), ledger)
    assert refusal is None and same["draw_id"] == "draw-0001"


def test_fresh_seeds_lie_above_every_used_one():
    ledger = [draw(1, "choosing", 2026, range(101, 119)), draw(2, "scoring", 7, range(1001, 1019))]
    draw_seed, first = ds.fresh_seeds(ledger)
    assert draw_seed == 2027 and first == 1019
    assert ds.check_draw(draw(3, "scoring", draw_seed, range(first, first + 6)), ledger) == (None, None)
    assert ds.fresh_seeds([]) == (1, 1001)


def test_ledger_round_trip_and_the_committed_ledger(tmp_path):
    path = tmp_path / "draws.json"
    ledger = [draw(1, "choosing", 5, range(1001, 1004))]
    ds.write_ledger(ledger, str(path))
    assert ds.read_ledger(str(path)) == ledger
    committed = ds.read_ledger()
    ids = [d["draw_id"] for d in committed]
    assert len(ids) == len(set(ids)) and all(d["purpose"] in ds.PURPOSES for d in committed)


def test_every_case_names_a_truth_the_scorer_reads():
    from taichi_cbr.studies.candidates import get_candidates
    from taichi_cbr.studies.scoring import read_truth

    names = {c.name for c in get_candidates()}
    for case in ds.CASES:
        truth = read_truth(case.truth)
        assert set(truth.effects) <= names, case.name
    assert not any("speed" in c.name for c in ds.CASES)  # a lab's rate is fixed by its standard
