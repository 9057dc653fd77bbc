"""A library of runs per specimen (studies/library.py): built from exactly the runs a diagnosis
submits, read by ``diagnose --library`` with no simulation, in both forms (folder, curves only),
and refused with a sentence when its settings differ or a run is missing.

One tiny diagnosis simulates its runs into a store first (the baseline on 2 seeds, the ball
stiffness grid: 6 runs, 2 formings); the library is then built into that same store, so every
later step reads what that diagnosis ran."""

import gzip
import json

import numpy as np
import pytest

from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.lab.recording import write_curve_csv
from taichi_cbr.lab.specimen import get_protocol
from taichi_cbr.lab.transforms import Seating
from taichi_cbr.studies.candidates import BaseSetup, get_candidates
from taichi_cbr.studies.diagnosis import DiagnosisConfig, DiagnosisError, diagnose
from taichi_cbr.studies.diagnosis_runs import baseline_setup, diagnosis_jobs, simulated_curves
from taichi_cbr.studies.executor import SerialExecutor
from taichi_cbr.studies.lab_curve import lab_like_recording
from taichi_cbr.studies.library import build_library, open_library, pack_library

SPEC = named_specimen("single-4.75", porosity=0.56)
PENETRATION = PenetrationConfig(speed_m_s=0.05)  # 50 mm/s: these tests check the library, not quasi-static physics
PARAMS = MicroParameters(contact_model="linear")
SEEDS = (1, 2)
CANDIDATES = ("ball_stiffness", "seating")  # one simulated grid (0.2, 5) and one transform (no run)
CONFIG = DiagnosisConfig(seeds=SEEDS, candidates=CANDIDATES, confirm=False)


def _base():
    return BaseSetup(SPEC, get_protocol("tiny"), PARAMS, PENETRATION)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A seating recording, the diagnosis that simulates, and the library built into its store."""
    root = tmp_path_factory.mktemp("library")
    store = root / "store"
    ex = SerialExecutor()
    curves = simulated_curves(SPEC, baseline_setup(_base()), SEEDS, executor=ex, store_dir=store)
    x = np.linspace(0, 8, 401)
    mean = np.mean([np.interp(x, d, f) for d, f in curves], axis=0)
    x, mean = Seating(1.5, 1.0).apply(x, mean)
    depth, force = lab_like_recording(np.concatenate([[0.0], x]), np.concatenate([[0.0], mean]))
    force = np.maximum(force * (1 + np.random.default_rng(7).normal(0, 0.02, force.size)), 0.0)
    force[0] = 0.0
    recording = root / "seating.csv"
    write_curve_csv(recording, depth, force)
    simulating = diagnose(str(recording), SPEC, preset="tiny", params=PARAMS, config=CONFIG, penetration=PENETRATION,
                          executor=ex, out_dir=root / "simulated", store_dir=store, progress=False, plot=False)
    lines = []
    library = build_library(_base(), SEEDS, get_candidates(CANDIDATES), store, ex, say=lines.append)
    return root, str(recording), store, simulating, library, lines


def _from_library(built, library, **kw):
    root, recording = built[0], built[1]
    return diagnose(recording, kw.pop("spec", SPEC), preset="tiny", params=kw.pop("params", PARAMS),
                    config=kw.pop("config", CONFIG), penetration=kw.pop("penetration", PENETRATION),
                    out_dir=root / kw.pop("out", "from_library"), library=library, progress=False, plot=False)


def _same_verdict(a, b):
    assert a.verdict == b.verdict and a.message == b.message
    assert a.data["explanations"] == b.data["explanations"]
    assert a.data["posterior"] == b.data["posterior"]


def test_the_library_holds_exactly_the_runs_the_diagnosis_submitted(built):
    root, _recording, store, simulating, library, lines = built
    jobs = diagnosis_jobs(_base(), SEEDS, get_candidates(CANDIDATES))
    assert [(r["label"], r["seed"]) for r in library.manifest["runs"]] == [(label, s) for label, _setup, s in jobs]
    assert len(jobs) == 6  # the baseline and ball stiffness 0.2, 5 on 2 seeds; seating runs nothing
    ledger = [json.loads(line) for line in (store / "ledger.jsonl").read_text().splitlines()]
    asked = {(e["label"], e["key"]) for e in ledger if e["study"] == "diagnose" and e["kind"] == "run"
             and e["label"] != "planted"}  # the recording's curves, read by simulated_curves
    assert {(r["label"], r["key"]) for r in library.manifest["runs"]} == asked
    assert not [e for e in ledger if e["study"] == "library" and not e["from_disk"]]  # all read back
    assert lines[1].startswith("library: estimate: 0 runs")
    m = json.loads((store / "library.json").read_text())
    assert m["settings"]["seeds"] == list(SEEDS) and m["settings"]["specimen"]["name"] == "single-4.75"
    assert m["candidates"] == {"ball_stiffness": [0.2, 5.0]} and m["results_version"] == 1
    assert m["built"]["made_with"]["cpu"]["level"] and m["worker_s"] > 0


def test_diagnose_from_the_library_gives_the_simulating_verdict_and_runs_nothing(built):
    root, _recording, store, simulating, _library, _lines = built
    res = _from_library(built, store)
    _same_verdict(res, simulating)
    counts = json.loads((root / "from_library" / "diagnosis.json").read_text())["counts"]
    assert counts["simulations_run"] == 0 and counts["specimens_formed"] == 0
    assert counts["simulations_from_library"] == 6
    assert res.data["library"]["confirm"] is False and res.data["confirmation"]["asked"] is False
    assert "--confirm" in res.data["confirmation"]["why_not"]


def test_the_curves_only_file_is_small_and_reads_the_same(built):
    root, _recording, store, simulating, _library, _lines = built
    path = pack_library(store, root / "single-4.75.json.gz")
    assert path.stat().st_size < 60e3  # six curves of ~400 points
    with gzip.open(path, "rt") as f:
        data = json.load(f)
    assert set(data) == {"format", "manifest", "curves"} and len(data["curves"]) == 6
    res = _from_library(built, path, out="from_file")
    _same_verdict(res, simulating)
    assert res.data["library"]["form"] == "curves only" and res.data["counts"]["simulations_run"] == 0


def test_other_settings_and_missing_runs_are_refused_by_name(built, tmp_path):
    root, _recording, store, _simulating, _library, _lines = built
    with pytest.raises(DiagnosisError, match=r"other params settings: params\.ball_friction: the library's 0\.5"):
        _from_library(built, store, params=MicroParameters(contact_model="linear", ball_friction=0.3))
    with pytest.raises(DiagnosisError, match=r"other penetration settings: penetration\.speed_m_s"):
        _from_library(built, store, penetration=PenetrationConfig(speed_m_s=0.02))
    with pytest.raises(DiagnosisError, match=r"other seeds settings: seeds: the library's \[1, 2\]"):
        _from_library(built, store, config=DiagnosisConfig(seeds=(1, 3), candidates=CANDIDATES, confirm=False))
    with pytest.raises(DiagnosisError, match=r"other specimen settings: specimen\.porosity"):
        _from_library(built, store, spec=named_specimen("single-4.75", porosity=0.55))
    with pytest.raises(DiagnosisError, match=r"holds no runs of the candidate\(s\) rolling"):
        _from_library(built, store, config=DiagnosisConfig(seeds=SEEDS, candidates=("rolling",), confirm=False))
    with pytest.raises(DiagnosisError, match=r"a recorded porosity \(0\.5\)"):
        _from_library(built, store, config=DiagnosisConfig(seeds=SEEDS, candidates=CANDIDATES, confirm=False,
                                                           recorded_porosity=0.5))
    # a run missing from the file: named, not simulated
    packed = pack_library(store, tmp_path / "lib.json.gz")
    with gzip.open(packed, "rt") as f:
        data = json.load(f)
    gone = next(r for r in data["manifest"]["runs"] if r["label"] == "ball_stiffness=5" and r["seed"] == 2)
    del data["curves"][gone["key"]]
    with gzip.open(packed, "wt") as f:
        json.dump(data, f)
    with pytest.raises(DiagnosisError, match=r"holds no run of ball_stiffness=5 on seed 2.*runs no simulation"):
        _from_library(built, packed, out="missing")
    # another package version
    bad = dict(data, manifest=dict(data["manifest"], package_version="0.0.1"))
    with gzip.open(packed, "wt") as f:
        json.dump(bad, f)
    with pytest.raises(DiagnosisError, match=r"built by taichi_cbr 0\.0\.1"):
        _from_library(built, packed, out="old")


def test_cli_library_info_list_and_diagnose_from_it(built, capsys):
    from taichi_cbr.cli import main

    root, recording, store, simulating, _library, _lines = built
    assert main(["library", "info", str(store)]) == 0
    out = capsys.readouterr().out
    assert "specimen single-4.75 (porosity 0.56), preset tiny, seeds 1 2" in out
    assert "candidates: ball_stiffness (0.2, 5)" in out and "6 runs" in out and "RESULTS_VERSION 1" in out
    assert "contact_model=linear" in out and "50 mm/s" in out
    assert main(["library", "list", str(store)]) == 0
    assert "· 6 runs ·" in capsys.readouterr().out
    # the specimen, porosity, preset, seeds, candidates, speed and contact model are the library's
    assert main(["diagnose", "--recording", recording, "--library", str(store), "--out", str(root / "cli"),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "6 runs read, 0 simulated; no confirmation at the fitted values (--confirm asks for them)" in out
    data = json.loads((root / "cli" / "diagnosis.json").read_text())
    assert data["verdict"] == simulating.verdict and data["message"] == simulating.message
    assert main(["diagnose", "--recording", recording, "--library", str(store), "--set", "ball_friction=0.3",
                 "--out", str(root / "cli2"), "--quiet"]) == 2
    assert "params.ball_friction" in capsys.readouterr().err


def test_the_shipped_library_answers_a_gradation_one_diagnosis_without_simulating(tmp_path, capsys):
    """The package ships gradation one's library with the fast preset (docs/diagnosis.md, "The shipped
    library"): it opens, holds the default diagnosis' runs (the default set, seeds 1 2 3), and
    ``diagnose --specimen gradation-one`` reads it instead of simulating (the default null seeds
    4-9 included). The recording is the library's own baseline seed 1 read like a lab."""
    from taichi_cbr.cli import main
    from taichi_cbr.lab.specimen import default_porosity
    from taichi_cbr.studies.diagnosis import default_null_seeds
    from taichi_cbr.studies.library import library_settings, shipped_libraries, shipped_library_for

    paths = [p for p in shipped_libraries() if p.name == "gradation-one-fast.json.gz"]
    assert paths, "taichi_cbr/data/libraries/gradation-one-fast.json.gz is missing"
    lib = open_library(paths[0])
    spec = named_specimen("gradation-one", porosity=default_porosity("gradation-one", "fast"))
    settings = library_settings(BaseSetup(spec, get_protocol("fast"), MicroParameters(), PenetrationConfig()), (1, 2, 3),
                                default_null_seeds((1, 2, 3)))
    assert shipped_library_for(settings, get_candidates()) is not None
    # another seed set is not held: no shipped library, the diagnosis would simulate
    assert shipped_library_for({**settings, "seeds": [1, 2]}, get_candidates()) is None
    assert shipped_library_for({**settings, "null_seeds": []}, get_candidates()) is None
    base = next(r for r in lib.manifest["runs"] if r["label"] == "baseline" and r["seed"] == 1)
    got = lib.result(base["key"])
    depth, force = lab_like_recording(np.asarray(got["depth_mm"]), np.asarray(got["force_kN"]))
    recording = tmp_path / "g1.csv"
    write_curve_csv(recording, depth, force)
    assert main(["diagnose", "--recording", str(recording), "--specimen", "gradation-one", "--workers", "0",
                 "--out", str(tmp_path / "diag")]) in (0, 1)
    err = capsys.readouterr().err
    assert "the library shipped with the package (gradation-one-fast.json.gz)" in err
    data = json.loads((tmp_path / "diag" / "diagnosis.json").read_text())
    assert data["counts"]["simulations_run"] == 0 and data["library"]["form"] == "curves only"
    assert 0 < data["counts"]["simulations_from_library"] <= len(lib.manifest["runs"])


def test_a_diagnosis_with_a_node_left_out_reads_the_rest_from_the_store(built, tmp_path):
    """``candidate_table`` (benchmarks/grid_nodes.py): the ball stiffness grid without its x5 node
    keeps x0.2 and the baseline's x1, and every run comes from the store."""
    from dataclasses import replace

    root, recording, store, _simulating, _library, _ = built
    stiffness, seating = get_candidates(CANDIDATES)
    fewer = replace(stiffness, grid=(0.2,), grid_for=None)
    res = diagnose(recording, SPEC, preset="tiny", params=PARAMS, config=CONFIG, penetration=PENETRATION,
                   executor=SerialExecutor(), out_dir=tmp_path / "fewer", store_dir=store, progress=False, plot=False,
                   candidate_table=(fewer, seating))
    assert res.data["counts"]["simulations_run"] == 0
    row = next(r for r in res.data["candidates"] if r["name"] == "ball_stiffness")
    assert [g["value"] for g in row["grid"]] == pytest.approx([0.2, 1.0])
