"""The scores of diagnoses against an answer key (taichi_cbr/studies/scoring.py), on hand-made diagnosis.json dicts."""

import pytest

from taichi_cbr.studies import scoring as sc


def diagnosis(members, others=()):
    """A diagnosis.json as scored: the set ``members`` [(name, p)] and the other hypotheses."""
    set_ = [{"name": n, "probability": p} for n, p in members]
    return {"verdict": "x", "explanations": set_, "posterior": set_ + [{"name": n, "probability": p} for n, p in others]}


def test_read_truth_forms():
    assert sc.read_truth("none").kind == "none"
    assert sc.read_truth("outside").kind == "outside"
    t = sc.read_truth("rolling")
    assert (t.kind, t.effects, t.group) == ("effect", ("rolling",), "effect")
    assert sc.read_truth("rolling+wall_friction").effects == ("rolling", "wall_friction")
    assert sc.read_truth(["rolling", "wall_friction"]).kind == "pair"
    t = sc.read_truth({"truth": "outside", "group": "grading", "beyond_scatter": True, "note": "ignored"})
    assert (t.kind, t.group, t.beyond_scatter) == ("outside", "grading", True)


@pytest.mark.parametrize("bad", [3, "", "a+b+c", "rolling+rolling", "none+rolling", {"group": "x"},
                                 {"truth": "none", "beyond_scatter": "yes"}])
def test_read_truth_refuses(bad):
    with pytest.raises(ValueError):
        sc.read_truth(bad)


def test_answer_key_drops_csv_and_refuses_duplicates():
    assert set(sc.read_answer_key({"a.csv": "none", "b": "rolling"})) == {"a", "b"}
    with pytest.raises(ValueError, match="twice"):
        sc.read_answer_key({"a.csv": "none", "a": "none"})
    with pytest.raises(ValueError):
        sc.read_answer_key({})


def test_coverage_rules():
    t = sc.read_truth
    assert sc.covers(t("none"), diagnosis([("rolling", 0.6), ("baseline", 0.35)]))
    assert not sc.covers(t("none"), diagnosis([("rolling", 0.95)]))
    assert sc.covers(t("rolling"), diagnosis([("rolling", 0.95)]))
    assert sc.covers(t("rolling"), diagnosis([("wall_friction+rolling", 0.95)]))  # a pair with it as one half
    assert not sc.covers(t("rolling"), diagnosis([("wall_friction", 0.95)]))
    pair = t("rolling+wall_friction")
    assert sc.covers(pair, diagnosis([("wall_friction+rolling", 0.95)]))
    assert sc.covers(pair, diagnosis([("wall_friction", 0.95)]))  # either half
    assert not sc.covers(pair, diagnosis([("rolling+crushing", 0.95)]))
    out = t("outside")
    assert sc.covers(out, diagnosis([("rolling", 0.6), ("discrepancy", 0.35)]))
    assert sc.covers(out, diagnosis([("rolling", 0.45), ("density", 0.3), ("hertz", 0.2)]))  # it cannot tell
    assert not sc.covers(out, diagnosis([("rolling", 0.95)]))
    assert not sc.covers(out, diagnosis([("rolling", 0.55), ("density", 0.4)]))
    assert not sc.covers(t("none"), None)


def test_confident_wrong_and_fixed_denominator():
    key = sc.read_answer_key({"free": "none", "roll": {"truth": "rolling", "beyond_scatter": True},
                              "out": {"truth": "outside", "group": "ball friction", "beyond_scatter": False},
                              "failed": {"truth": "density", "beyond_scatter": True}})
    diags = {"free": diagnosis([("baseline", 0.92)], [("rolling", 0.05), ("discrepancy", 0.03)]),
             "roll": diagnosis([("rolling", 0.7), ("density", 0.25)], [("baseline", 0.05)]),
             "out": diagnosis([("density", 0.97)], [("discrepancy", 0.03)]),
             "failed": None}
    s = sc.score_diagnoses(key, diags)
    assert s["n"] == 4 and len(s["recordings"]) == 4 and s["diagnosed"] == 3
    assert s["recordings"]["out"]["confident"] == "density"
    assert s["coverage"]["count"] == 2 and s["coverage"]["of"] == 4  # the failed one counts as a miss
    assert s["confident_wrong"]["count"] == 1  # density named for an outside effect
    assert s["mean_set_size"] == pytest.approx((1 + 2 + 1) / 3)
    assert s["effect_free_with_baseline"] == {"count": 1, "of": 1, "fraction": 1.0}
    assert s["effects_beyond_scatter"]["count"] == 2 and s["effects_beyond_scatter"]["of"] == 3
    assert s["mean_truth_probability"] == pytest.approx((0.92 + 0.7 + 0.03 + 0.0) / 4)
    assert s["groups"]["ball friction"]["coverage"]["count"] == 0
    text = sc.format_scores(s)
    assert "no diagnosis (a miss)" in text and "CONFIDENT AND WRONG" in text


def test_reliability_bins():
    key = sc.read_answer_key({"a": "rolling", "b": "rolling"})
    diags = {"a": diagnosis([("rolling", 0.95)], [("baseline", 0.05)]),
             "b": diagnosis([("density", 0.95)], [("rolling", 0.05)])}
    table = sc.score_diagnoses(key, diags)["reliability"]
    top, bottom = table[-1], table[0]
    assert (top["n"], top["truth_rate"]) == (2, 0.5)
    assert (bottom["n"], bottom["truth_rate"]) == (2, 0.5)
    assert all(b["n"] == 0 and b["truth_rate"] is None for b in table[1:-1])
    # a probability of exactly 1 falls in the last bin
    one = sc.reliability_table([{"stated": [(1.0, True), (0.0, False)]}])
    assert one[-1]["n"] == 1 and one[0]["n"] == 1


def test_diagnosis_of_a_recording_not_in_the_key_is_refused():
    with pytest.raises(ValueError, match="does not have"):
        sc.score_diagnoses(sc.read_answer_key({"a": "none"}), {"b": diagnosis([("baseline", 1.0)])})


def test_outside_scorer_reads_folders_and_counts_a_missing_diagnosis(tmp_path, capsys):
    """benchmarks/score_diagnoses.py: diagnosis.json files matched by folder name (else by the
    recording's stem), the key's recording without a diagnosis counted as a miss."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import score_diagnoses

    (tmp_path / "OUT" / "X").mkdir(parents=True)
    (tmp_path / "OUT" / "elsewhere").mkdir()
    (tmp_path / "OUT" / "X" / "diagnosis.json").write_text(json.dumps(diagnosis([("rolling", 0.93)])))
    by_stem = {**diagnosis([("baseline", 0.6), ("density", 0.35)]), "recording": {"paths": ["/lab/Y.csv"]}}
    (tmp_path / "OUT" / "elsewhere" / "diagnosis.json").write_text(json.dumps(by_stem))
    key = tmp_path / "key.json"
    key.write_text(json.dumps({"X.csv": "rolling", "Y": "none", "Z": "outside"}))
    assert score_diagnoses.main(["--key", str(key), str(tmp_path / "OUT"), "--json", str(tmp_path / "s.json")]) == 0
    scores = json.loads((tmp_path / "s.json").read_text())
    assert scores["coverage"] == {"count": 2, "of": 3, "fraction": 2 / 3}
    assert not scores["recordings"]["Z"]["diagnosed"]
    assert "coverage of the 90 % set: 2/3" in capsys.readouterr().out
    key.write_text(json.dumps({"X": "rolling"}))  # a diagnosis of a recording the key lacks
    assert score_diagnoses.main(["--key", str(key), str(tmp_path / "OUT")]) == 2
