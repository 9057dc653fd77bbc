"""Parallel specimens combined as the standard asks (taichi_cbr.lab.parallel_specimens), and
``taichi-cbr run --replicates`` on tiny specimens."""

import json

import pytest

from taichi_cbr.lab.parallel_specimens import coefficient_of_variation, combine, report_rounding


def test_three_close_specimens_of_agreeing_density_give_their_mean():
    res = combine([100.0, 106.0, 110.0], [2.10, 2.11, 2.12])
    assert res.cv_all == pytest.approx(0.0476, abs=2e-3) and res.dropped is None
    assert res.cbr_mean_percent == pytest.approx(105.33, abs=0.01) and "mean of 3" in res.rule
    assert res.reported_percent == 110.0  # above 100 %: to the nearest 10 %
    assert res.density_spread_g_cm3 == pytest.approx(0.02)


def test_a_coefficient_of_variation_above_12_percent_drops_the_farthest_specimen():
    res = combine([184.0, 234.0, 400.0], [1.70, 1.71, 1.70])
    assert res.cv_all > 0.12 and res.dropped == 2
    assert res.cbr_mean_percent == pytest.approx(209.0) and res.reported_percent == 210.0
    assert "C_v" in res.rule and "specimen 3" in res.rule


def test_dry_densities_apart_by_more_than_0_03_drop_the_farthest_in_density():
    res = combine([50.0, 52.0, 51.0], [2.00, 2.01, 2.05])
    assert res.cv_all <= 0.12 and res.dropped == 2 and "dry densities" in res.rule
    assert res.cbr_mean_percent == pytest.approx(51.0) and res.reported_percent == 50.0  # below 100 %: to 5 %


def test_astm_reports_each_specimen_and_drops_nothing():
    res = combine([184.0, 234.0, 400.0], [1.70, 1.71, 1.70], standard="astm-d1883")
    assert res.dropped is None and res.reported_percent is None
    assert res.cbr_mean_percent == pytest.approx(272.67, abs=0.01)


def test_the_rule_is_for_three_and_says_so_otherwise():
    two = combine([10.0, 20.0])
    assert two.dropped is None and two.cbr_mean_percent == 15.0 and "3 parallel" in two.rule and two.notes
    assert "screening" in combine([42.0]).rule
    with pytest.raises(ValueError, match="cbr_percent"):
        combine([float("nan"), 1.0, 2.0])
    with pytest.raises(ValueError, match="standard"):
        combine([1.0, 2.0, 3.0], standard="bs1377")


def test_report_rounding_and_the_sample_coefficient_of_variation():
    assert report_rounding(97.4) == 95.0 and report_rounding(97.6) == 100.0 and report_rounding(184.2) == 180.0
    assert report_rounding(105.0) == 100.0 and report_rounding(115.0) == 120.0  # a tie goes to the even multiple
    assert coefficient_of_variation([1.0, 2.0, 3.0]) == pytest.approx(0.5)  # s = 1 (n - 1), mean 2


def test_cli_run_replicates_writes_each_specimen_and_the_combination(tmp_path, capsys):
    from taichi_cbr.cli import main

    out = tmp_path / "par"
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--replicates", "2", "--seed", "4",
                 "--speed", "50", "--no-snapshots", "--quiet", "--workers", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 parallel specimens, seeds 4, 5" in text and "rule: mean of 2" in text
    r = json.loads((out / "result.json").read_text())
    assert r["format"] == "taichi_cbr.parallel_specimens/1" and r["seeds"] == [4, 5]
    assert [s["folder"] for s in r["specimens"]] == ["specimen-1-seed-4", "specimen-2-seed-5"]
    for s in r["specimens"]:
        single = json.loads((out / s["folder"] / "result.json").read_text())
        assert single["seed"] == s["seed"] and single["cbr"]["cbr_percent"] == s["cbr_percent"]
        assert (out / s["folder"] / "report.html").is_file()
        assert 0.3 < s["porosity"] < 0.8 and s["dry_density_g_cm3"] == pytest.approx((1 - s["porosity"]) * 2.7)
    assert r["combined"]["cbr_mean_percent"] == pytest.approx(sum(s["cbr_percent"] for s in r["specimens"]) / 2)
    assert r["made_with"]["cpu"]["level"]
    assert "Parallel specimens" in (out / "report.html").read_text()


def test_cli_replicates_refuses_a_specimen_file_and_a_count_out_of_range(tmp_path, capsys):
    from taichi_cbr.cli import main

    assert main(["run", "--specimen-file", str(tmp_path / "x.npz"), "--replicates", "3", "--out", str(tmp_path)]) == 2
    assert "--replicates" in capsys.readouterr().err
    assert main(["run", "--replicates", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--replicates must be in [1, 10]" in capsys.readouterr().err
