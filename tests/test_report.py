"""report.html: one self-contained page per output folder (run, calibration, validation, sweep, diagnosis)."""

import base64
import json
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from taichi_cbr import __version__
from taichi_cbr.studies import report
from taichi_cbr.studies.calibration import calibrate, validate
from taichi_cbr.studies.diagnosis_report import write_diagnosis_json
from taichi_cbr.studies.study_record import RecordError, write_record
from taichi_cbr.lab.cbr import compute_cbr
from taichi_cbr.cli import main
from taichi_cbr.studies.executor import SerialExecutor, TaskFuture, _LazyFuture
from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.recording import write_curve_csv
from taichi_cbr.studies.sweep import build_grid, run_sweep


# --------------------------------------------------------------------------- reading a page
class Page(HTMLParser):
    """What a test needs of a page: tags, images, links, tables (cell texts) and all text, with runs of
    white space (no-break spaces too) read as one space."""

    def __init__(self, text: str):
        super().__init__()
        self.tags, self.images, self.links, self.tables, self.words = [], [], [], [], []
        self._cell = None
        self._caption = None
        self.feed(text)
        self.close()
        self.text = " ".join(" ".join(self.words).split())

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.tags.append(tag)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag in ("a", "link"):
            self.links.append(attrs.get("href", ""))
        if tag == "table":
            self.tables.append({"caption": "", "rows": []})
        if tag == "tr":
            self.tables[-1]["rows"].append([])
        if tag in ("td", "th"):
            self._cell = []
        if tag == "caption":
            self._caption = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1]["rows"][-1].append(" ".join("".join(self._cell).split()))
            self._cell = None
        if tag == "caption":
            self.tables[-1]["caption"] = " ".join("".join(self._caption).split())
            self._caption = None

    def handle_data(self, data):
        self.words.append(data)
        if self._cell is not None:
            self._cell.append(data)
        if self._caption is not None:
            self._caption.append(data)

    def table(self, caption_start: str) -> list[list[str]]:
        """The rows of the table whose caption starts with ``caption_start``."""
        found = [t["rows"] for t in self.tables if t["caption"].startswith(caption_start)]
        assert len(found) == 1, f"{len(found)} tables captioned {caption_start!r}"
        return found[0]

    def row(self, first_cell: str) -> list[str]:
        """The one table row whose first cell is ``first_cell``."""
        rows = [r for t in self.tables for r in t["rows"] if r and r[0] == first_cell]
        assert len(rows) == 1, f"{len(rows)} rows start with the cell {first_cell!r}"
        return rows[0]


def read_page(folder) -> Page:
    return Page((Path(folder) / "report.html").read_text(encoding="utf-8"))


def assert_self_contained(page: Page):
    """No script, every image a data URI, every link a file of the folder or an anchor (no network)."""
    assert "script" not in page.tags and "iframe" not in page.tags
    assert page.images and all(src.startswith("data:image/") for src in page.images), \
        [s[:40] for s in page.images if not s.startswith("data:image/")]
    for href in page.links:
        assert href.startswith("#") or ("/" not in href and ":" not in href), href


def embedded(src: str) -> bytes:
    return base64.b64decode(src.split(",", 1)[1])


def kn(value) -> str:
    return f"{value:.3f} kN"


def pct(value) -> str:
    return f"{value:.1f} %"


# --------------------------------------------------------------------------- a hand-made run folder
def seating_curve():
    """A force-depth curve with a concave-upward start (the seating correction applies)."""
    d = np.round(np.arange(0, 8.0001, 0.02), 6)
    f = np.where(d < 1.0, 0.8 * d ** 2, 0.8 + 1.6 * (d - 1.0) - 0.04 * (d - 1.0) ** 2)
    return d, f


def make_run_folder(folder: Path, snapshots=False) -> dict:
    """result.json and curve.csv as 'taichi-cbr run' writes them (the fields the page reads)."""
    folder.mkdir(parents=True, exist_ok=True)
    d, f = seating_curve()
    write_curve_csv(folder / "curve.csv", d, f, header_comments={"package": f"taichi_cbr {__version__}"})
    cbr = compute_cbr(d, f).to_dict()
    for key in ("corrected_depth_mm", "corrected_force_kN"):
        cbr.pop(key)
    layers = [{"layer": k, "balls_placed": 90, "generation_zone_m": [0.04 * (k - 1), 0.194], "target_height_m": 0.04 * k,
               "compacted_height_m": 0.04 * k - 1e-4, "rebound_height_m": 0.04 * k - 1e-4,
               "peak_plate_stress_Pa": 4.1e5 - 1e5 * k, "porosity": 0.59 + 0.004 * k} for k in (1, 2, 3)]
    stages = [{"layer": k, "stage": s, "sim_time_s": 0.2, "wall_time_s": 1.5, "note": ""}
              for k in (1, 2, 3) for s in ("generation", "gravity", "compaction", "plate removal")]
    result = {
        "package": "taichi_cbr", "package_version": __version__,
        "specimen": {"name": "single-9.5", "porosity_target": 0.61, "diameter_m": 0.075, "height_m": 0.12},
        "preset": "tiny", "seed": 7, "cbr": cbr,
        "forces": {"force_at_2.5_mm_kN": 2.9876, "force_at_5_mm_kN": 6.5432, "force_at_8_mm_kN": 10.1234},
        "penetration": {"speed_m_s": 0.05, "inertial_number": 2.5e-4, "static_fraction": 0.81, "stages": []},
        "forming": {"specimen": "single-9.5", "mould_radius_m": 0.0375, "mould_height_m": 0.194,
                    "specimen_height_m": 0.12, "target_porosity": 0.61, "classes": ["9.5-13.2 mm"],
                    "counts_planned": [270], "counts_placed": [270], "layers": layers, "stages": stages,
                    "porosity": 0.6006, "coordination_number": 2.5407, "n_balls": 270, "sim_time_s": 1.05,
                    "wall_time_s": 70.4, "dt_s": 2.11e-5, "resumed_from_layer": 0},
        "parameters": {"protocol": {"name": "tiny", "vibration_cycles": 0}, "micro": MicroParameters().to_dict(),
                       "penetration": {"max_depth_mm": 8.0}, "engine": {"local_damping": 0.7}, "dt_s": 2.11e-5,
                       "standard": "gbt50123", "arch": "cpu", "threads": None, "snapshots": snapshots},
        "times": {"forming_wall_s": 70.4, "penetration_wall_s": 12.3, "total_wall_s": 83.9, "render_s_per_frame": None},
        "notes": list(cbr["notes"]) + ["an engineer should read this note"],
    }
    (folder / "result.json").write_text(json.dumps(result, indent=2))
    return result


def test_run_page_is_self_contained_html_with_the_numbers_of_result_json(tmp_path):
    result = make_run_folder(tmp_path / "run")
    path = report.write_report(tmp_path / "run")
    assert path == tmp_path / "run" / "report.html"
    page = read_page(tmp_path / "run")
    assert page.tags[0] == "html" and page.tags.count("section") >= 8
    assert_self_contained(page)
    c = result["cbr"]
    assert c["seating_applied"]  # the curve needs the correction: the page must say so
    row = page.row("GB/T 50123-2019 (result.json)")
    assert row[1] == pct(c["cbr_percent"])
    assert row[2].startswith(pct(c["cbr_2_5_percent"])) and row[3].startswith(pct(c["cbr_5_0_percent"]))
    assert row[5] == f"{kn(c['force_2_5_kN'])} / {kn(c['force_5_0_kN'])}"
    assert row[6] == f"applied, offset {c['seating_offset_mm']:.3f} mm"
    assert f"cuts the depth axis at {c['seating_offset_mm']:.3f} mm" in page.text
    # the other standard, computed from curve.csv
    astm = compute_cbr(*seating_curve(), standard="astm-d1883")
    assert page.row("ASTM D1883 (computed by this report from curve.csv)")[1] == pct(astm.cbr_percent)
    assert page.row("force at 5 mm")[1] == kn(result["forces"]["force_at_5_mm_kN"])
    assert page.row("balls")[1] == "270"
    assert page.row("porosity")[1] == "0.601 (target 0.610)"
    assert page.row("coordination number")[1] == "2.54"
    assert [r[0] for r in page.table("Layers")[1:]] == ["1", "2", "3"]
    assert len(page.table("Stages")) == 1 + len(result["forming"]["stages"])
    assert page.row("total")[1] == "83.9 s"
    assert dict(page.table("micro")[1:])["ball_friction"] == "0.5"
    assert dict(page.table("run")[1:])["standard"] == "gbt50123"
    for note in result["notes"]:
        assert note in page.text
    # no picture files: the curve is drawn from curve.csv, and the page says why there are no stills
    assert len(page.images) == 1
    assert "without snapshots (--no-snapshots)" in page.text
    assert f"taichi_cbr {__version__}" in page.text


def png_bytes(color, size=(60, 80)) -> bytes:
    image = np.zeros((*size, 3), np.uint8)
    image[:, : size[1] // 2] = color
    return iio.imwrite("<bytes>", image, extension=".png")


def noisy_gif(path: Path, frames=12, size=(120, 160)):
    rng = np.random.default_rng(0)
    iio.imwrite(path, rng.integers(0, 255, (frames, *size, 3), dtype=np.uint8), extension=".gif", duration=125, loop=0)


def test_pictures_are_embedded_and_a_large_animation_is_shown_lighter_with_a_link(tmp_path, monkeypatch):
    folder = tmp_path / "run"
    make_run_folder(folder, snapshots=True)
    (folder / "specimen.png").write_bytes(png_bytes((200, 30, 30)))
    (folder / "section_8mm.png").write_bytes(png_bytes((30, 200, 30)))
    noisy_gif(folder / "forming.gif", frames=2, size=(40, 40))
    noisy_gif(folder / "penetration.gif")
    big = (folder / "penetration.gif").stat().st_size
    monkeypatch.setattr(report, "MAX_EMBED_BYTES", big // 2)
    page = read_page(report.write_report(folder).parent)
    assert_self_contained(page)
    data = [embedded(src) for src in page.images]
    assert (folder / "specimen.png").read_bytes() in data and (folder / "section_8mm.png").read_bytes() in data
    assert (folder / "forming.gif").read_bytes() in data  # small: embedded as it is
    lighter = [d for d in data if d.startswith(b"GIF") and d != (folder / "forming.gif").read_bytes()]
    assert len(lighter) == 1 and len(lighter[0]) <= big // 2
    assert iio.imread(lighter[0], index=None).shape[1:3] == (60, 80)  # half of 120 x 160
    assert "penetration.gif" in page.links and "is larger than the" in page.text
    # a limit no copy fits: the page links the file and embeds nothing of it
    monkeypatch.setattr(report, "MAX_EMBED_BYTES", 100)
    page = read_page(report.write_report(folder).parent)
    assert not any(embedded(src).startswith(b"GIF") for src in page.images)
    assert {"forming.gif", "penetration.gif"} <= set(page.links)


# --------------------------------------------------------------------------- calibration, validation, sweep
def synthetic_force(k, d, seed):
    """F = a_seed (k / 1e7)^0.3 d^1.2 kN, a_seed = 1 + 0.05 (seed - 2): two seeds give an envelope."""
    return (1 + 0.05 * (seed - 2)) * (k / 1e7) ** 0.3 * d ** 1.2


def synthetic_simulation(params, seed):
    k = params.ball_stiffness_N_per_m or 0.98e7
    d = np.linspace(0, 8, 401)
    # distinct wall times and porosities: the report finds a trial's simulations by them
    force = synthetic_force(k, d, seed)
    return {"depth_mm": d.tolist(), "force_kN": force.tolist(),
            "forces_kN": {f"{x:g}": float(np.interp(x, d, force)) for x in (2.5, 5.0, 8.0)},
            "cbr": {"cbr_percent": 3.0 * seed}, "penetration": {"wall_time_s": k * 1e-7 + seed, "inertial_number": 1e-4},
            "forming": {"n_balls": 270, "porosity": 0.6 + 0.001 * seed, "coordination_number": 2.5,
                        "wall_time_s": 1.0}}


class SyntheticExecutor(SerialExecutor):
    """Runs the calibration's and the sweep's tasks as synthetic curves in this process (no Taichi)."""

    def submit(self, fn, *args, **kwargs):
        name = fn.__name__
        if name == "form_specimen_task":
            spec, preset, params, seed = args
            task = (lambda: {"checkpoint": f"seed {seed}".encode(), "forming": {}, "wall_s": 0.0})
        elif name == "penetrate_task":
            checkpoint, spec, preset, params = args[:4]
            task = (lambda: synthetic_simulation(params, int(checkpoint.decode().split()[1])))
        elif name == "virtual_test_task":
            spec, preset, params, seed = args[:4]
            task = (lambda: synthetic_simulation(params, seed))
        else:
            task = (lambda: fn(*args, **kwargs))
        return TaskFuture(_LazyFuture(task, (), {}), "serial")


def lab_recording(path, k=0.88e7):
    depth = np.arange(0, 8.01, 0.5)
    write_curve_csv(path, depth, synthetic_force(k, depth, 2))
    return str(path)


def test_calibration_page_shows_the_verdict_the_fit_the_trials_and_the_envelope(tmp_path):
    lab = lab_recording(tmp_path / "lab.csv")
    out = tmp_path / "cal"
    result = calibrate(lab, named_specimen("single-9.5"), preset="tiny", seeds=(1, 3), executor=SyntheticExecutor(),
                       out_dir=out, progress=False)
    assert result.status == "fit"
    assert main(["report", str(out)]) == 0
    page = read_page(out)
    assert_self_contained(page)
    data = json.loads((out / "calibration.json").read_text())
    assert "fit" in page.text and data["message"] in page.text
    trials = page.table("Every trial")
    assert [int(r[0]) for r in trials[1:]] == [t["index"] for t in data["trials"]]
    assert [r[3] for r in trials[1:]] == [f"{t['max_error_percent']:.1f}" for t in data["trials"]]
    err = data["final_error"]
    rows = page.table("Error at every counted depth")[1:]
    assert [r[0] for r in rows] == [f"{d:g}" for d in err["depths_mm"]]
    assert [r[3] for r in rows] == [f"{e:+.1f}" for e in err["relative_error_percent"]]
    caption = next(t["caption"] for t in page.tables if t["caption"].startswith("Error at every counted depth"))
    assert f"max {pct(err['max_error_percent'])}" in caption
    assert "the shaded band spans the seeds' curves" in page.text  # the envelope of the confirmation's two seeds
    assert len(page.table("The recording")) == 1 + 17  # 0, 0.5, ..., 8 mm
    assert len(page.images) == 2  # the envelope figure and calibration.png


def test_validation_page_shows_the_verdict_and_the_error(tmp_path):
    lab = lab_recording(tmp_path / "lab.csv", k=3e7)  # far from the Table 3 stiffness: outside 5 %
    out = tmp_path / "val"
    data = validate(lab, named_specimen("single-9.5"), MicroParameters(), preset="tiny", seeds=(1, 3),
                    tolerance_percent=5.0, executor=SyntheticExecutor(), out_dir=out, progress=False)
    assert not data["within_tolerance"]
    page = read_page(report.write_report(out).parent)
    assert_self_contained(page)
    assert "outside the tolerance" in page.text and data["message"] in page.text
    assert [r[0] for r in page.table("Per seed")[1:]] == ["1", "3"]
    assert "the shaded band spans the seeds' curves" in page.text


def synthetic_sweep_task(task):
    if task["ball_stiffness"] == 2e8:
        raise RuntimeError("the specimen gave way")
    return synthetic_simulation(MicroParameters(ball_stiffness_N_per_m=task["ball_stiffness"]), task["seed"])


def test_sweep_page_has_the_table_and_the_curves_of_the_finished_tasks(tmp_path):
    tasks = build_grid({"specimen": ["single-9.5"], "seed": [1, 2], "ball_stiffness": [2e6, 2e7, 2e8]},
                       {"preset": "tiny"})
    out = tmp_path / "sweep"
    run_sweep(tasks, out, SyntheticExecutor(), progress=False, task_fn=synthetic_sweep_task)
    page = read_page(report.write_report(out).parent)
    assert_self_contained(page)
    rows = page.table("One row per task")
    assert rows[0][:4] == ["seed", "ball stiffness (N/m)", "status", "CBR (%)"] and len(rows) == 1 + 6
    assert [r[2] for r in rows[1:]].count("failed") == 2
    assert [r[3] for r in rows[1:] if r[2] == "ok"] == ["3", "3", "6", "6"]  # cbr_percent, as sweep.csv holds it
    assert [r[1] for r in rows[1:4]] == ["2e+06", "2e+07", "2e+08"]
    assert "curves of the 4 finished tasks overlaid" in page.text
    assert "RuntimeError: the specimen gave way" in page.text


# --------------------------------------------------------------------------- diagnosis
def test_a_diagnosis_writes_its_data_and_a_page_that_report_rebuilds(tmp_path, capsys):
    (tmp_path / "creep.png").write_bytes(png_bytes((20, 20, 200)))
    data = {"title": "Why does the specimen creep?", "subject": {"run": "runs/g1"},
            "summary": {"static fraction": 0.41}, "findings": ["the force falls by 59 % when the indenter stops"],
            "warnings": ["one seed only"],
            "tables": [{"caption": "Force during the hold", "columns": ["t (ms)", "F (kN)"], "rows": [[0, 0.104],
                                                                                                      [10, 0.042]]}],
            "figures": [{"file": "creep.png", "caption": "force during the hold"}], "parameters": {"hold_ms": 10}}
    write_diagnosis_json(tmp_path, data)  # the diagnosis writes its file, the page is built from it
    path = report.write_report(tmp_path)
    stored = json.loads((tmp_path / "diagnosis.json").read_text())
    assert stored["package_version"] == __version__ and stored["findings"] == data["findings"]
    (tmp_path / "report.html").unlink()
    assert main(["report", str(tmp_path)]) == 0 and path.exists()
    page = read_page(tmp_path)
    assert_self_contained(page)
    assert embedded(page.images[0]) == (tmp_path / "creep.png").read_bytes()
    assert page.table("Force during the hold")[2] == ["10", "0.042"]
    assert "the force falls by 59 %" in page.text and "one seed only" in page.text
    assert page.row("hold_ms")[1] == "10"
    with pytest.raises(RecordError, match="field 'findings' must be a list"):
        write_diagnosis_json(tmp_path, {"title": "t", "findings": "no list"})
    with pytest.raises(RecordError, match="missing field 'title'"):
        write_diagnosis_json(tmp_path, {})
    (tmp_path / "diagnosis.json").write_text(json.dumps({"title": "t", "findings": "no list"}))
    with pytest.raises(report.ReportError, match="field 'findings' must be a list"):
        report.write_report(tmp_path)


# --------------------------------------------------------------------------- bad input
def test_bad_folders_are_one_line_errors_naming_the_file_or_field(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.strip() == f"taichi-cbr: error: {tmp_path / 'nope'}: no such folder"
    assert main(["report", str(tmp_path)]) == 2
    assert "not an output folder of taichi-cbr" in capsys.readouterr().err
    (tmp_path / "forming_layer1.npz").write_bytes(b"")
    assert main(["report", str(tmp_path)]) == 2
    assert "has not finished" in capsys.readouterr().err
    (tmp_path / "result.json").write_text("{not json")
    assert main(["report", str(tmp_path)]) == 2
    assert "result.json: not valid JSON" in capsys.readouterr().err
    (tmp_path / "result.json").write_text(json.dumps({"specimen": {}, "preset": "tiny", "seed": 1}))
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "result.json: missing field 'cbr'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "report.html").exists()


# --------------------------------------------------------------------------- a real tiny run (CLI)
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny run with snapshots, and its specimen penetrated again without snapshots.

    Porosity 0.55 and 50 mm/s as in test_virtual_test.py: a specimen that carries a force, fast.
    """
    root = tmp_path_factory.mktemp("report_run")
    out = root / "run"
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--seed", "1", "--porosity", "0.55",
                 "--speed", "50", "--out", str(out), "--quiet", "--snapshot-interval", "0.05"]) == 0
    again = root / "again"
    assert main(["run", "--specimen-file", str(out / "specimen.npz"), "--out", str(again), "--quiet",
                 "--speed", "50", "--no-snapshots"]) == 0
    return out, again


def test_cli_run_writes_a_report_with_every_picture_and_the_numbers_of_result_json(tiny_run, capsys):
    out, again = tiny_run
    result = json.loads((out / "result.json").read_text())
    first = (out / "report.html").read_text(encoding="utf-8")
    assert main(["report", str(out)]) == 0  # rebuilt from the folder
    assert f"report: {out / 'report.html'}" in capsys.readouterr().out
    page = read_page(out)
    assert_self_contained(page)
    assert len(page.images) == 5  # curve.png, specimen.png, section_8mm.png, forming.gif, penetration.gif
    data = [embedded(src) for src in page.images]
    for name in ("curve.png", "specimen.png", "section_8mm.png"):
        assert (out / name).read_bytes() in data
    assert sum(d.startswith(b"GIF") for d in data) == 2
    c = result["cbr"]
    row = page.row(f"{c['standard']} (result.json)")
    assert row[1] == pct(c["cbr_percent"]) and row[2].startswith(pct(c["cbr_2_5_percent"]))
    assert page.row("force at 8 mm")[1] == kn(result["forces"]["force_at_8_mm_kN"])
    assert page.row("balls")[1] == str(result["forming"]["n_balls"])
    assert page.row("porosity")[1].startswith(f"{result['forming']['porosity']:.3f}")
    assert len(page.table("Layers")) == 1 + 3
    for note in result["notes"]:
        assert note in page.text
    size = (out / "report.html").stat().st_size
    assert size < 4e6, f"report.html is {size / 1e6:.1f} MB"
    # the page rebuilt from the same folder says the same (but for the time it was built)
    strip = [ln for ln in first.splitlines() if "report built" not in ln]
    assert strip == [ln for ln in (out / "report.html").read_text(encoding="utf-8").splitlines()
                     if "report built" not in ln]
    # without snapshots: no pictures, and the page says so
    page = read_page(again)
    assert_self_contained(page)
    assert len(page.images) == 1 and "without snapshots (--no-snapshots)" in page.text


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="headless screenshot needs Chromium (Debian package 'chromium'), "
                                             "not installed here")
def test_headless_chromium_screenshot_of_the_report_is_not_blank(tiny_run, tmp_path):
    out, _ = tiny_run
    shot = tmp_path / "shot.png"
    proc = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                           "--disable-component-update", "--disable-sync", "--no-first-run",
                           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1200,2000",
                           (out / "report.html").resolve().as_uri()], capture_output=True, text=True, timeout=120)
    assert shot.exists(), proc.stderr[-2000:]
    image = iio.imread(shot)[..., :3].astype(float)
    assert image.shape[:2] == (2000, 1200)
    gray = image.mean(axis=2)
    assert gray.std() > 20  # text, tables and figures; a blank page has none
    # the figures are in it: many colours, not only the text's greys
    assert len(np.unique(image.reshape(-1, 3)[::7], axis=0)) > 500


def test_any_study_record_gets_a_page_without_a_page_of_its_own(tmp_path):
    """A new study writes its result with study_record.write_record; the report shows it as it shows a diagnosis."""
    path = write_record(tmp_path, "creep_study.json", {
        "title": "Creep of gradation one", "summary": {"specimens": 2}, "findings": ["the force relaxes by 12 %"],
        "tables": [{"caption": "Hold", "columns": ["t (ms)", "F (kN)"], "rows": [[0, 0.1], [10, 0.088]]}],
        "parameters": {"hold_ms": 10}})
    stored = json.loads(path.read_text())
    assert stored["format"] == "taichi_cbr.study-record/1" and stored["package_version"] == __version__
    assert "cpu" in stored["made_with"]
    assert main(["report", str(tmp_path)]) == 0
    page = read_page(tmp_path)
    assert "script" not in page.tags and not page.images  # no figure given: none shown
    assert "Creep of gradation one" in page.text and "the force relaxes by 12 %" in page.text
    assert page.table("Hold")[2] == ["10", "0.088"] and page.row("hold_ms")[1] == "10"
