"""``report.html``: one self-contained page that a person reads instead of the files of a folder.

:func:`write_report` looks at what a command left in its ``--out`` folder and writes
``report.html`` beside it:

* ``result.json`` (``taichi-cbr run``): specimen, preset, seed, version, the CBR per standard
  with the seating note, the force-depth curve with the standard curve, the stills and the
  animations, the forming record, notes, wall times and every parameter;
* ``calibration.json`` (``calibrate``) and ``validation.json`` (``validate``): the verdict, the
  fit at every counted depth, the recording(s), the simulation envelope (the spread of the
  seeds' curves, from the simulation files of the run store the result names), the trials and
  the settings;
* ``sweep.csv`` (``sweep``): the table and the curves of the task files (``tasks/``) overlaid;
* ``diagnosis.json`` (``diagnose``) or any other study record
  (:func:`taichi_cbr.studies.study_record.write_record`): its summary, findings, tables, figures
  and parameters.

Each command writes its own result file; the page only reads them (``taichi-cbr`` writes it
after every command that has an ``--out`` folder).

The page is built from the files alone, so ``taichi-cbr report DIR`` rebuilds it for a
finished or resumed folder. It has no script and loads nothing: stills and matplotlib figures
are PNG data URIs, a GIF animation is a data URI up to :data:`MAX_EMBED_BYTES`; a larger one
is embedded as a lighter copy (half size, fewer frames) or, when none fits, not at all, and
the page says so and links the file beside it. The styles are in the page; it prints.
"""

from __future__ import annotations

import base64
import csv
import datetime as _dt
import io
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.io.files import write_atomically

__all__ = ["MAX_EMBED_BYTES", "REPORT_NAME", "ReportError", "write_report",
           "build_report"]

REPORT_NAME = "report.html"
#: largest animation (GIF) embedded in the page, bytes; a larger one is linked instead
MAX_EMBED_BYTES = 1_500_000
KINDS = ("diagnosis.json", "calibration.json", "validation.json", "sweep.csv", "result.json")

PICTURES = (("specimen.png", "Formed specimen (before penetration)"),
            ("section_8mm.png", "Vertical section at the end of penetration, coloured by displacement"),
            ("forming.gif", "Forming: three layers, gravity, vibration, plate compaction"),
            ("penetration.gif", "Penetration of the 50 mm indenter to 8 mm"))


class ReportError(ValueError):
    """A folder or file the report cannot be built from (the message names it)."""


# ----------------------------------------------------------------------------- page blocks
def _kv(rows) -> dict:
    return {"type": "kv", "rows": [(k, _text(v)) for k, v in rows]}


def _table(columns, rows, caption: str = "") -> dict:
    return {"type": "table", "columns": list(columns), "rows": [[_text(v) for v in r] for r in rows],
            "caption": caption}


def _notes(items, level: str = "note") -> dict:
    return {"type": "notes", "entries": [str(i) for i in items], "level": level}


def _para(text: str) -> dict:
    return {"type": "text", "text": text}


def _row(blocks, kind: str = "") -> dict:
    """Blocks side by side; ``kind="figures"`` puts two to a row on a wide page."""
    return {"type": "row", "blocks": [b for b in blocks if b], "kind": kind}


def _section(title: str, *blocks, anchor: str | None = None) -> dict:
    return {"title": title, "id": anchor or title.lower().replace(" ", "-"), "blocks": [b for b in blocks if b]}


def _fmt(value, spec: str = ".4g", unit: str = "") -> str:
    """A number for the page: 'n/a' for None / NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    text = f"{value:{spec}}"
    return f"{text}\u00a0{unit}" if unit else text  # a no-break space: the unit stays with its number


def _text(value) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        return _fmt(value, ".6g")
    if isinstance(value, (list, tuple, dict)) and not value:
        return "(none)"
    if isinstance(value, (list, tuple)):
        return ", ".join(_text(v) for v in value)
    if isinstance(value, dict):
        return "; ".join(f"{k}: {_text(v)}" for k, v in value.items())
    return str(value)


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    """``[("protocol.layers", 3), ...]``: every leaf of a nested dict, in order (a dict keyed by
    numbers, such as a per-class stiffness, is one value)."""
    out = []
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and v and not all(_is_number_key(x) for x in v):
            out += _flatten(v, name + ".")
        else:
            out.append((name, v))
    return out


def _is_number_key(key) -> bool:
    try:
        float(key)
        return True
    except ValueError:
        return False


# ----------------------------------------------------------------------------- images
def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _figure_from_file(folder: Path, name: str, caption: str, notices: list) -> dict:
    """An embedded picture of ``folder/name``.

    A GIF over :data:`MAX_EMBED_BYTES` is embedded as a lighter copy (half size, then every
    other frame, until it fits) with a link to the file and a line saying so; when no copy
    fits, only the link.
    """
    path = folder / name
    fig = {"type": "figure", "caption": caption, "alt": caption, "src": None, "href": None, "missing": None}
    if not path.is_file():
        fig["missing"] = f"{name} is not in this folder."
        return fig
    size = path.stat().st_size
    mime = "image/gif" if name.endswith(".gif") else "image/png"
    if mime == "image/gif" and size > MAX_EMBED_BYTES:
        lighter = _lighter_gif(path, MAX_EMBED_BYTES)
        fig["href"] = name
        if lighter is None:
            fig["missing"] = (f"{name} ({size / 1e6:.1f} MB) is larger than the {MAX_EMBED_BYTES / 1e6:g} MB this page "
                              "embeds per animation: open the file beside the page:")
        else:
            data, how = lighter
            fig["src"] = _data_uri(data, mime)
            fig["missing"] = (f"{name} ({size / 1e6:.1f} MB) is larger than the {MAX_EMBED_BYTES / 1e6:g} MB this page "
                              f"embeds per animation: shown {how} ({len(data) / 1e6:.1f} MB); the full animation is "
                              "the file beside the page:")
        notices.append(fig["missing"].rstrip(":") + ".")
        return fig
    fig["src"] = _data_uri(path.read_bytes(), mime)
    return fig


def _lighter_gif(path: Path, limit: int) -> tuple[bytes, str] | None:
    """A copy of a GIF at 1/scale of its size and every step-th frame that fits in ``limit`` bytes."""
    import imageio.v3 as iio

    frames = iio.imread(path, index=None)
    duration = float(iio.immeta(path).get("duration", 125))
    step, scale = 1, 2
    while scale <= 8 and step <= 8:
        h, w = frames.shape[1] // scale, frames.shape[2] // scale
        small = np.stack([f[:h * scale, :w * scale, :3].reshape(h, scale, w, scale, 3).mean(axis=(1, 3))
                          for f in frames[::step]]).astype(np.uint8)
        data = iio.imwrite("<bytes>", small, extension=".gif", duration=duration * step, loop=0)
        if len(data) <= limit:
            every = {1: "every frame", 2: "every other frame"}.get(step, f"every {step}th frame")
            return data, f"at 1/{scale} of its size, {every}"
        if step < scale:
            step *= 2
        else:
            scale *= 2
    return None


def _figure_from_plot(fig_mpl, caption: str) -> dict:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig_mpl.savefig(buf, format="png")
    plt.close(fig_mpl)
    return {"type": "figure", "caption": caption, "alt": caption, "src": _data_uri(buf.getvalue(), "image/png"),
            "href": None, "missing": None}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ----------------------------------------------------------------------------- reading files
def _refuse_constant(token: str):
    raise ValueError(f"{token} is not a JSON number (taichi-cbr writes only finite numbers)")


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(), parse_constant=_refuse_constant)
    except OSError as exc:
        raise ReportError(f"{path}: cannot be read ({exc.strerror})") from None
    except ValueError as exc:
        raise ReportError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object")
    return data


def _require(data: dict, path: Path, *fields: str) -> None:
    for name in fields:
        if name not in data:
            raise ReportError(f"{path}: missing field {name!r}")


def _mtime(path: Path) -> str:
    return _dt.datetime.fromtimestamp(path.stat().st_mtime).isoformat(sep=" ", timespec="seconds")


def _read_curve(path: Path):
    from taichi_cbr.lab.recording import RecordingError, read_recording

    if not path.is_file():
        return None
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        raise ReportError(str(exc)) from None
    return np.asarray(rec.depth_mm), np.asarray(rec.force_kN)


def _header(title: str, subtitle: str, meta_rows) -> dict:
    return {"title": title, "subtitle": subtitle, "meta": _kv(meta_rows)["rows"]}


def _built_row():
    return ("report built", f"{_dt.datetime.now().isoformat(sep=' ', timespec='seconds')} by taichi_cbr "
                            f"{__version__}")


# ----------------------------------------------------------------------------- run
def _cbr_row(name: str, c: dict, origin: str) -> list:
    d1, d2 = c["depths_mm"]
    return [f"{name} ({origin})", _fmt(c.get("cbr_percent"), ".1f", "%"),
            f"{_fmt(c.get('cbr_2_5_percent'), '.1f', '%')} at {d1:g} mm",
            f"{_fmt(c.get('cbr_5_0_percent'), '.1f', '%')} at {d2:g} mm",
            _fmt(c.get("governing_depth_mm"), "g", "mm"),
            f"{_fmt(c.get('force_2_5_kN'), '.3f', 'kN')} / {_fmt(c.get('force_5_0_kN'), '.3f', 'kN')}",
            "applied, offset " + _fmt(c.get("seating_offset_mm"), ".3f", "mm") if c.get("seating_applied")
            else "not applied"]


def _seating_text(c: dict) -> str:
    if c.get("seating_applied"):
        return (f"Seating correction ({c['standard']}): the start of the curve is concave upward; the tangent at its "
                f"steepest point cuts the depth axis at {c['seating_offset_mm']:.3f} mm, which is taken as the new "
                "zero of penetration (the standard depths are read from there).")
    return (f"Seating correction ({c['standard']}): not applied; the curve does not start concave upward, so the "
            "standard depths are read on the recorded depths.")


def _curve_plot(depth, force, standard: str, title: str) -> dict:
    """The force-depth curve with the standard curve, drawn from curve.csv as the run draws curve.png."""
    from taichi_cbr.lab.cbr import compute_cbr
    from taichi_cbr.lab.virtual_test import plot_curve

    cbr = compute_cbr(depth, force, standard=standard)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "curve.png"
        plot_curve(path, depth, force, cbr, title, standard)
        src = _data_uri(path.read_bytes(), "image/png")
    return {"type": "figure", "caption": "Force-depth curve with the standard (CBR 100 %) curve, drawn by the report "
                                         "from curve.csv (curve.png is not in this folder)",
            "alt": "force-depth curve", "src": src, "href": None, "missing": None}


def _run_page(folder: Path) -> dict:
    from taichi_cbr.lab.cbr import STANDARDS, compute_cbr

    path = folder / "result.json"
    r = _read_json(path)
    from taichi_cbr.lab.parallel_specimens import PARALLEL_FORMAT

    if r.get("format") == PARALLEL_FORMAT:
        return _parallel_page(folder, r)
    _require(r, path, "specimen", "preset", "seed", "cbr", "forces", "forming", "parameters", "times", "notes")
    c = r["cbr"]
    spec = r["specimen"]
    params = r["parameters"]
    standard = params.get("standard", "gbt50123")
    notices: list[str] = []
    version = r.get("package_version", "unknown")
    header = _header(
        f"Virtual CBR test: {spec.get('name')}",
        f"preset {r['preset']} · seed {r['seed']} · CBR {_fmt(c['cbr_percent'], '.1f', '%')} ({c['standard']})",
        [("specimen", spec.get("name")), ("preset", r["preset"]), ("seed", r["seed"]),
         ("package version", f"taichi_cbr {version}"), ("results written", f"{_mtime(path)} (result.json)"),
         ("run id", f"{r['run'].get('run_id')} (attempt {r['run'].get('attempt')})" if r.get("run") else "n/a"),
         ("folder", str(folder.resolve())), _built_row()])

    # the CBR: the run's standard from result.json, the other standard from curve.csv
    curve = _read_curve(folder / "curve.csv")
    rows = [_cbr_row(c["standard"], c, "result.json")]
    for key, std in STANDARDS.items():
        if key != standard and curve is not None:
            try:
                other = compute_cbr(*curve, standard=key).to_dict()
            except ValueError as exc:
                notices.append(f"{std.name}: no CBR from curve.csv ({exc})")
            else:
                rows.append(_cbr_row(std.name, other, "computed by this report from curve.csv"))
    f = r["forces"]
    cbr_section = _section(
        "CBR result",
        _table(["standard", "CBR", "CBR at 1st depth", "CBR at 2nd depth", "governing depth",
                "force at 1st / 2nd depth (corrected)", "seating correction"], rows),
        _para(_seating_text(c)),
        _para("Forces at the recorded depths (no seating correction), mean over 0.1 mm:"),
        _kv([("force at 2.5 mm", _fmt(f.get("force_at_2.5_mm_kN"), ".3f", "kN")),
             ("force at 5 mm", _fmt(f.get("force_at_5_mm_kN"), ".3f", "kN")),
             ("force at 8 mm", _fmt(f.get("force_at_8_mm_kN"), ".3f", "kN"))]),
        anchor="cbr")

    notes_section = _section("Notes and warnings", _notes(r["notes"], "warning") if r["notes"]
                             else _para("No notes."), anchor="notes")

    if (folder / "curve.png").is_file():
        curve_fig = _figure_from_file(folder, "curve.png",
                                      "Force-depth curve with the 2.5 / 5 mm points and the standard (CBR 100 %) curve",
                                      notices)
    elif curve is not None:
        curve_fig = _curve_plot(*curve, standard, f"{spec.get('name')} · preset {r['preset']} · seed {r['seed']}")
    else:
        curve_fig = _para("Neither curve.png nor curve.csv is in this folder: no curve to show.")
    curve_section = _section("Force-depth curve", curve_fig, anchor="curve")

    present = [name for name, _ in PICTURES if (folder / name).is_file()]
    from_checkpoint = r["times"].get("forming_wall_s") == 0.0 and "forming.gif" not in present
    if present:
        pictures = [_row([_figure_from_file(folder, name, caption, notices) for name, caption in PICTURES
                          if not (from_checkpoint and name == "forming.gif")], "figures")]
        if from_checkpoint:
            pictures.append(_para("The specimen was loaded from a checkpoint (--specimen-file): no forming animation."))
    elif params.get("snapshots") is False:
        pictures = [_para("No pictures: this run was made without snapshots (--no-snapshots), so there are no stills "
                          "or animations to show.")]
    elif params.get("snapshots"):
        pictures = [_para("No pictures: the run asked for snapshots but off-screen rendering was unavailable (see the "
                          "notes), so there are no stills or animations to show.")]
    else:
        pictures = [_para("No pictures: none of specimen.png, section_8mm.png, forming.gif, penetration.gif is in "
                          "this folder.")]
    pictures_section = _section("Specimen and animations", *pictures, anchor="pictures")

    fm = r["forming"]
    forming_section = _section(
        "Forming record",
        _kv([("balls", fm.get("n_balls")), ("porosity", f"{_fmt(fm.get('porosity'), '.3f')} (target "
                                                       f"{_fmt(fm.get('target_porosity'), '.3f')})"),
             ("coordination number", _fmt(fm.get("coordination_number"), ".2f")),
             ("mould radius / height", f"{_fmt(fm.get('mould_radius_m', 0) * 1e3, '.1f', 'mm')} / "
                                       f"{_fmt(fm.get('mould_height_m', 0) * 1e3, '.1f', 'mm')}"),
             ("specimen height", _fmt(fm.get("specimen_height_m", 0) * 1e3, ".1f", "mm")),
             ("simulated time", _fmt(fm.get("sim_time_s"), ".4g", "s")),
             ("wall time", _fmt(fm.get("wall_time_s"), ".1f", "s")),
             ("time step", _fmt(fm.get("dt_s"), ".3e", "s")),
             ("resumed after layer", fm.get("resumed_from_layer"))]),
        _table(["size class (mm)", "balls planned", "balls placed"],
               zip(fm.get("classes", []), fm.get("counts_planned", []), fm.get("counts_placed", [])),
               "Balls per size class"),
        _table(["layer", "balls placed", "generation zone (mm)", "target height (mm)", "compacted height (mm)",
                "rebound height (mm)", "peak plate stress (kPa)", "porosity"],
               [[ly["layer"], ly["balls_placed"],
                 " - ".join(f"{z * 1e3:.1f}" for z in ly["generation_zone_m"]),
                 _fmt(ly["target_height_m"] * 1e3, ".1f"), _fmt(ly["compacted_height_m"] * 1e3, ".1f"),
                 _fmt(ly["rebound_height_m"] * 1e3, ".1f"), _fmt(ly["peak_plate_stress_Pa"] / 1e3, ".1f"),
                 _fmt(ly["porosity"], ".3f")] for ly in fm.get("layers", [])],
               "Layers (heights measured from the base)"),
        _table(["layer", "stage", "simulated time (s)", "wall time (s)", "note"],
               [[s["layer"], s["stage"], _fmt(s["sim_time_s"], ".4g"), _fmt(s["wall_time_s"], ".1f"), s.get("note", "")]
                for s in fm.get("stages", [])], "Stages"),
        anchor="forming")

    pen = r.get("penetration", {})
    penetration_section = _section(
        "Penetration",
        _kv([(k, v) for k, v in pen.items() if k != "stages"]),
        _table(["stage", "detail"], [[s.get("stage", ""), _text({k: v for k, v in s.items() if k != "stage"})]
                                     if isinstance(s, dict) else [_text(s), ""] for s in pen.get("stages", [])],
               "Penetration stages") if pen.get("stages") else None,
        anchor="penetration")

    t = r["times"]
    times_section = _section(
        "Wall times",
        _kv([("forming", _fmt(t.get("forming_wall_s"), ".1f", "s")),
             ("penetration", _fmt(t.get("penetration_wall_s"), ".1f", "s")),
             ("total", _fmt(t.get("total_wall_s"), ".1f", "s")),
             ("rendering per frame", _fmt(t.get("render_s_per_frame"), ".2f", "s"))]),
        _table(["estimate", "value"], _flatten(r["estimate"]), "The cost estimated before the run")
        if isinstance(r.get("estimate"), dict) else None,
        anchor="times")
    registry = params.get("registry") or {}
    groups = {k: v for k, v in params.items() if isinstance(v, dict) and k != "registry"}
    groups["run"] = {k: v for k, v in params.items() if not isinstance(v, dict)}
    groups["specimen"] = spec
    parameters_section = _section(
        "Parameters",
        _para("Every parameter of the run, as result.json records it ('parameters', 'specimen'); None is the "
              "default of the field (e.g. ball stiffness None: paper Table 3 per class)."),
        _table(["parameter", "value", "unit", "stage", "source"],
               [[name, e.get("value"), e.get("unit"), e.get("stage"), e.get("source")] for name, e in registry.items()],
               "The parameter registry: every micro-parameter and switch, where it acts and where its value came from")
        if registry else None,
        _row([_table(["parameter", "value"], _flatten(values), name) for name, values in groups.items()]),
        anchor="parameters")
    sections = [cbr_section, notes_section, curve_section, pictures_section, forming_section, penetration_section,
                times_section, parameters_section, _files_section(folder)]
    return {"header": header, "sections": sections, "notices": notices}


def _parallel_page(folder: Path, r: dict) -> dict:
    """``run --replicates N``: each specimen, their combination by the standard's rule, their curves."""
    path = folder / "result.json"
    _require(r, path, "specimen", "preset", "seeds", "standard", "specimens", "combined", "times")
    c = r["combined"]
    notices: list[str] = []
    result_text = (f"CBR {_fmt(c['cbr_mean_percent'], '.1f', '%')}" + (
        f", reported {_fmt(c['reported_percent'], '.0f', '%')}" if c.get("reported_percent") is not None else ""))
    header = _header(
        f"Parallel specimens: {r['specimen'].get('name')}",
        f"preset {r['preset']} · seeds {', '.join(map(str, r['seeds']))} · {result_text}",
        [("specimen", r["specimen"].get("name")), ("preset", r["preset"]), ("seeds", r["seeds"]),
         ("standard", r["standard"]), ("package version", f"taichi_cbr {r.get('package_version')}"),
         ("made with", _text(r.get("made_with", {}).get("cpu", {}))), ("folder", str(folder.resolve())),
         _built_row()])
    rows = [[s["index"], s["seed"], _fmt(s["cbr_percent"], ".1f", "%"), _fmt(s.get("cbr_2_5_percent"), ".1f", "%"),
             _fmt(s.get("cbr_5_0_percent"), ".1f", "%"), _fmt(s["porosity"], ".3f"),
             _fmt(s["dry_density_g_cm3"], ".3f", "g/cm3"),
             "dropped" if c.get("dropped") == s["index"] - 1 else "kept", f"{s['folder']}/report.html"]
            for s in r["specimens"]]
    combined = _section(
        "CBR of the material",
        _table(["specimen", "seed", "CBR", "CBR at 2.5 mm", "CBR at 5 mm", "porosity", "dry density", "rule",
                "its report"], rows, "Each parallel specimen (its own folder holds every file of its run)"),
        _kv([("mean of all", _fmt(c["mean_all_percent"], ".1f", "%")), ("coefficient of variation C_v",
                                                                        _fmt(100 * c["cv_all"], ".1f", "%")),
             ("dry density spread", _fmt(c.get("density_spread_g_cm3"), ".3f", "g/cm3")), ("rule", c["rule"]),
             ("CBR (mean the rule gives)", _fmt(c["cbr_mean_percent"], ".1f", "%")),
             ("reported", _fmt(c.get("reported_percent"), ".0f", "%") if c.get("reported_percent") is not None
              else "each specimen (ASTM D1883)"), ("rule from", c.get("rule_source"))]),
        _notes(c.get("notes", []), "note") if c.get("notes") else None, anchor="cbr")
    curves = []
    for s in r["specimens"]:
        curve = _read_curve(folder / s["folder"] / "curve.csv")
        if curve is None:
            notices.append(f"{s['folder']}/curve.csv is missing: its curve is not drawn")
        else:
            curves.append((s, curve))
    figure = _para("No curve.csv in the specimens' folders: no curves to show.")
    if curves:
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
        for s, (d, f) in curves:
            ax.plot(d, f, lw=1.2, label=f"specimen {s['index']} (seed {s['seed']}), CBR {s['cbr_percent']:.1f} %")
        ax.set_xlabel("penetration depth (mm)")
        ax.set_ylabel("force (kN)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        figure = _figure_from_plot(fig, "Force-depth curves of the parallel specimens")
    notes = [f"specimen {s['index']}: {n}" for s in r["specimens"] for n in s.get("notes", [])]
    sections = [combined, _section("Force-depth curves", figure, anchor="curve"),
                _section("Notes of the specimens' runs", _notes(notes, "warning") if notes else _para("No notes."),
                         anchor="notes"),
                _section("Wall time", _kv([("total", _fmt(r["times"].get("total_wall_s"), ".1f", "s")),
                                           ("executor", r.get("executor"))]), anchor="times"),
                _files_section(folder)]
    return {"header": header, "sections": [s for s in sections if s], "notices": notices}


def _files_section(folder: Path) -> dict:
    rows = [[p.name + ("/" if p.is_dir() else ""), "" if p.is_dir() else _fmt(p.stat().st_size / 1e3, ".1f", "kB")]
            for p in sorted(folder.iterdir()) if p.name != REPORT_NAME and not p.name.startswith(".")]
    return _section("Files in the folder", _table(["file", "size"], rows), anchor="files")


# ----------------------------------------------------------------------------- calibration and validation
def _lab_rows(paths) -> tuple[list, object]:
    """(rows of a table, LabCurve or None) of the recordings, when they can still be read."""
    from taichi_cbr.studies.lab_curve import load_lab_curve

    try:
        lab = load_lab_curve(paths)
    except (ValueError, OSError):
        return [], None
    rows = [[_fmt(d, "g"), _fmt(f, ".3f"), _fmt(s, ".3f") if len(paths) > 1 else "",
             "yes" if c else "no"] for d, f, s, c in zip(lab.depth_mm, lab.force_kN, lab.std_kN, lab.counted)]
    return rows, lab


def _seed_curves(store, per_seed: list) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The curves (seed, depth, force) of the simulations a trial's per-seed entries name: the run
    store's ``runs/<run_key>.json`` (:mod:`taichi_cbr.studies.run_store`) of each entry's ``run_key``;
    an entry whose run is not there (the store was moved or cleared) is left out."""
    found = []
    for p in per_seed:
        if store is None or not p.get("run_key"):
            continue
        try:
            data = json.loads((Path(store) / "runs" / f"{p['run_key']}.json").read_text())
            res = data["result"]
            found.append((int(data["seed"]), np.asarray(res["depth_mm"], float), np.asarray(res["force_kN"], float)))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return sorted(found, key=lambda s: s[0])


def _store_of(folder: Path, store_dir) -> Path | None:
    """The run store a result file names (relative: to the working directory it was run in, else to the folder)."""
    if not store_dir:
        return None
    p = Path(store_dir)
    return p if p.is_absolute() or p.exists() else folder / p.name


def _envelope_plot(lab, counted_error: dict, curves, title: str, trial_label: str) -> dict:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.6), dpi=100)
    if curves:
        grid = np.linspace(0.0, 8.0, 401)
        stack = np.array([np.interp(grid, d, f) for _, d, f in curves])
        if len(curves) > 1:
            ax.fill_between(grid, stack.min(axis=0), stack.max(axis=0), color="#1f4e79", alpha=0.2, lw=0,
                            label=f"simulation envelope (min - max of {len(curves)} seeds)")
        ax.plot(grid, stack.mean(axis=0), color="#1f4e79", lw=1.5,
                label=f"{trial_label}: mean of {len(curves)} seed(s)")
    depths = counted_error.get("depths_mm", [])
    ax.plot(depths, counted_error.get("virtual_force_kN", []), "s", ms=4, mfc="none", color="#c0392b",
            label="virtual force at the counted depths")
    if lab is not None:
        ax.errorbar(lab.depth_mm, lab.force_kN, yerr=lab.std_kN if len(lab.paths) > 1 else None, fmt="o", ms=3.5,
                    color="black", capsize=2, label="recording" + (f" (mean of {len(lab.paths)})"
                                                                   if len(lab.paths) > 1 else ""), zorder=5)
    else:
        ax.plot(depths, counted_error.get("lab_force_kN", []), "o", ms=3.5, color="black",
                label="recording at the counted depths")
    ax.set_xlabel("penetration depth (mm)")
    ax.set_ylabel("penetration force (kN)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_xlim(0, 8.0)
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    caption = (f"The recording and the simulations of the {trial_label}: the shaded band spans the seeds' curves"
               if len(curves) > 1 else f"The recording and the simulation of the {trial_label}")
    if not curves:
        caption = (f"The recording and the virtual force of the {trial_label} at the counted depths (the simulation "
                   "files under trials/ are not in this folder, so the curves are not drawn)")
    return _figure_from_plot(fig, caption)


def _error_table(err: dict) -> dict:
    return _table(["depth (mm)", "recording (kN)", "virtual (kN)", "error (%)"],
                  [[_fmt(d, "g"), _fmt(a, ".3f"), _fmt(b, ".3f"), _fmt(e, "+.1f")]
                   for d, a, b, e in zip(err["depths_mm"], err["lab_force_kN"], err["virtual_force_kN"],
                                         err["relative_error_percent"])],
                  f"Error at every counted depth: max {_fmt(err['max_error_percent'], '.1f', '%')}, mean "
                  f"{_fmt(err['mean_error_percent'], '.1f', '%')}, bias {_fmt(err['bias_percent'], '+.1f', '%')} "
                  f"(worst at {_fmt(err['worst_depth_mm'], 'g', 'mm')})")


def _per_seed_table(per_seed) -> dict:
    return _table(["seed", "max error (%)", "mean error (%)", "bias (%)", "balls", "porosity", "CBR (%)",
                   "penetration wall (s)", "from disk"],
                  [[p["seed"], _fmt(p["max_error_percent"], ".1f"), _fmt(p["mean_error_percent"], ".1f"),
                    _fmt(p["bias_percent"], "+.1f"), p.get("n_balls"), _fmt(p.get("porosity"), ".3f"),
                    _fmt(p.get("cbr_percent"), ".1f"), _fmt(p.get("penetration_wall_s"), ".1f"),
                    p.get("from_disk")] for p in per_seed], "Per seed")


def _recordings_section(paths) -> tuple[dict, object]:
    rows, lab = _lab_rows(paths)
    blocks = [_notes([str(p) for p in paths], "note")]
    if lab is not None:
        blocks.append(_table(["depth (mm)", "force (kN)", "std over replicates (kN)", "counted"], rows,
                             "The recording" + (f"s averaged ({len(paths)} replicates)" if len(paths) > 1 else "")))
    else:
        blocks.append(_para("The recording files cannot be read from here (moved, or a relative path from another "
                            "folder): the fit below shows the recorded force at the counted depths as the command "
                            "stored it."))
    return _section("Recordings", *blocks, anchor="recordings"), lab


def _calibration_page(folder: Path) -> dict:
    path = folder / "calibration.json"
    data = _read_json(path)
    _require(data, path, "status", "message", "specimen", "preset", "seeds", "trials", "best", "final_error")
    notices: list[str] = []
    spec = data["specimen"]
    header = _header(
        f"Calibration: {spec.get('name')}", f"{', '.join(data.get('parameters', []))} · preset {data['preset']} · "
                                            f"seeds {_text(data['seeds'])} · {data['status']}",
        [("specimen", spec.get("name")), ("preset", data["preset"]), ("seeds", data["seeds"]),
         ("parameters calibrated", data.get("parameters")), ("package version", f"taichi_cbr "
                                                                                f"{data.get('package_version')}"),
         ("results written", f"{_mtime(path)} (calibration.json)"), ("folder", str(folder.resolve())), _built_row()])
    final = data.get("confirmation") or data["best"]
    trial_label = "confirmation run" if data.get("confirmation") else "best trial"
    verdict = _section(
        "Verdict",
        {"type": "verdict", "ok": data["status"] == "fit", "label": data["status"].replace("_", " "),
         "text": data["message"]},
        _kv([("stopping reason", data.get("stopping_reason")),
             ("tolerance", _fmt((data.get("error_measure") or {}).get("tolerance_percent"), "g", "%")),
             ("simulations", _text(data.get("counts", {}))), ("wall time", _fmt(data.get("wall_s"), ".1f", "s"))]),
        _notes(data.get("notes") or [], "warning"), anchor="verdict")
    recordings, lab = _recordings_section(data.get("recordings", []))
    curves = _seed_curves(_store_of(folder, (data.get("settings") or {}).get("store_dir")), final.get("per_seed", []))
    calibrated = _kv([(k, v) for k, v in (data.get("calibrated") or {}).items()]
                     + [("per-class ball stiffness (N/m)", data.get("per_class_ball_stiffness_N_per_m"))])
    fit = _section(
        "Fit",
        calibrated,
        _row([_envelope_plot(lab, data["final_error"], curves,
                             f"{spec.get('name')} · {data['preset']} · {trial_label}", trial_label),
              _figure_from_file(folder, "calibration.png", "The coarse trials, the best and the confirmation against "
                                                            "the recording (calibration.png)", notices)], "figures"),
        _row([_error_table(data["final_error"]), _per_seed_table(final.get("per_seed", []))]),
        anchor="fit")
    scatter = data.get("scatter") or {}
    trials = _section(
        "Trials",
        _table(["#", "phase", "values", "max error (%)", "mean error (%)", "bias (%)", "seed band (%)",
                "reused specimens"],
               [[t["index"], t["phase"], _text(t["values"]), _fmt(t["max_error_percent"], ".1f"),
                 _fmt(t["mean_error_percent"], ".1f"), _fmt(t["bias_percent"], "+.1f"),
                 _fmt(t.get("seed_band_percent"), ".1f"), t.get("reused_specimens")] for t in data["trials"]],
               "Every trial, in the order run (values: the parameters it set; errors of the mean curve over the "
               "seeds)"),
        _table(["parameter", "method", "bracket", "best value", "stopping reason", "trials"],
               [[s["parameter"], s["method"], s.get("bracket"), s.get("best_value"), s.get("stopping_reason"),
                 s.get("trials")] for s in data.get("search", [])], "Searches"),
        _kv([("seed band", _fmt(scatter.get("seed_band_percent"), ".2f", "%")),
             ("seed bias band", _fmt(scatter.get("seed_bias_band_percent"), ".2f", "%")),
             ("not distinguishable from the best", scatter.get("indistinguishable_range")),
             ("meaning", scatter.get("meaning"))]),
        anchor="trials")
    settings = _section(
        "Error measure and settings",
        _para((data.get("error_measure") or {}).get("definition", "")),
        _table(["setting", "value"], _flatten({"error_measure": {k: v for k, v in (data.get("error_measure") or {})
                                                                 .items() if k != "definition"},
                                               "settings": data.get("settings") or {},
                                               "base_params": data.get("base_params") or {},
                                               "final_params": data.get("final_params") or {},
                                               "specimen": spec})),
        anchor="settings")
    sections = [verdict, fit, recordings, trials, settings, _files_section(folder)]
    return {"header": header, "sections": sections, "notices": notices}


def _validation_page(folder: Path) -> dict:
    path = folder / "validation.json"
    data = _read_json(path)
    _require(data, path, "within_tolerance", "message", "specimen", "preset", "seeds", "curve_error", "per_seed")
    notices: list[str] = []
    spec = data["specimen"]
    ok = bool(data["within_tolerance"])
    header = _header(
        f"Validation: {spec.get('name')}", f"preset {data['preset']} · seeds {_text(data['seeds'])} · "
                                           f"{'within' if ok else 'outside'} the tolerance",
        [("specimen", spec.get("name")), ("preset", data["preset"]), ("seeds", data["seeds"]),
         ("package version", f"taichi_cbr {data.get('package_version')}"),
         ("results written", f"{_mtime(path)} (validation.json)"), ("folder", str(folder.resolve())), _built_row()])
    verdict = _section(
        "Verdict",
        {"type": "verdict", "ok": ok, "label": "within the tolerance" if ok else "outside the tolerance",
         "text": data["message"]},
        _kv([("tolerance", _fmt(data.get("tolerance_percent"), "g", "%")),
             ("seed band", _fmt(data.get("seed_band_percent"), ".2f", "%")),
             ("simulations", _text(data.get("counts", {}))), ("wall time", _fmt(data.get("wall_s"), ".1f", "s"))]),
        anchor="verdict")
    recordings, lab = _recordings_section(data.get("recordings", []))
    curves = _seed_curves(_store_of(folder, data.get("store_dir")), data["per_seed"])
    fit = _section(
        "Fit",
        _row([_envelope_plot(lab, data["curve_error"], curves,
                             f"validation · {spec.get('name')} · {data['preset']}", "validation run"),
              _figure_from_file(folder, "validation.png", "The virtual curve against the recording (validation.png)",
                                notices)], "figures"),
        _row([_error_table(data["curve_error"]), _per_seed_table(data["per_seed"])]),
        anchor="fit")
    params = _section("Parameters", _table(["parameter", "value"], _flatten({"params": data.get("params") or {},
                                                                            "specimen": spec})), anchor="parameters")
    sections = [verdict, fit, recordings, params, _files_section(folder)]
    return {"header": header, "sections": sections, "notices": notices}


# ----------------------------------------------------------------------------- sweep
def _cell_text(value) -> str:
    """A task value as sweep.csv writes it."""
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


SWEEP_LABELS = {"ball_stiffness": "ball stiffness (N/m)", "wall_stiffness": "wall stiffness (N/m)",
                "speed_mm_s": "speed (mm/s)", "cbr_percent": "CBR (%)", "cbr_2_5_percent": "CBR at 2.5 mm (%)",
                "cbr_5_0_percent": "CBR at 5 mm (%)", "force_2_5_kN": "force at 2.5 mm (kN)",
                "force_5_kN": "force at 5 mm (kN)", "force_8_kN": "force at 8 mm (kN)", "n_balls": "balls",
                "forming_wall_s": "forming wall (s)", "penetration_wall_s": "penetration wall (s)",
                "max_error_percent": "max error (%)", "mean_error_percent": "mean error (%)", "bias_percent": "bias (%)"}


def _sweep_label(column: str) -> str:
    """A sweep.csv column's heading on the page."""
    return SWEEP_LABELS.get(column, column.replace("_", " "))


def _sweep_page(folder: Path) -> dict:
    from taichi_cbr.studies.sweep import read_task_file

    path = folder / "sweep.csv"
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ReportError(f"{path}: cannot be read ({exc.strerror})") from None
    comments = [ln[1:].strip() for ln in lines if ln.startswith("#")]
    rows = list(csv.DictReader(ln for ln in lines if not ln.startswith("#")))
    if not rows:
        raise ReportError(f"{path}: no rows")
    missing = [k for k in ("status", "cbr_percent") if k not in rows[0]]
    if missing:
        raise ReportError(f"{path}: missing column {missing[0]!r}")
    header = list(rows[0])
    axes = header[:header.index("status")]  # the task's parameters come first, then its results
    varying = [k for k in axes if len({row[k] for row in rows}) > 1]
    # the failures are listed under the table; a column empty in every row is left out
    result_cols = [k for k in rows[0] if k not in axes and k != "error" and any(row[k] for row in rows)]

    def cell(k, text):
        if k in ("status", "error", "specimen", "preset"):
            return text
        if text == "" and k in axes:
            return "default"
        v = _number(text)
        return text if v is None else _fmt(v, ".4g")

    fixed = [(k, cell(k, rows[0][k])) for k in axes if k not in varying]

    # the task files of the table's rows (matched on the parameters as the table writes them)
    records = {}
    if (folder / "tasks").is_dir():
        for p in sorted((folder / "tasks").glob("*.json")):
            rec = read_task_file(p)
            if rec is not None and rec.get("status") == "ok":
                records[tuple(_cell_text(rec["task"].get(k)) for k in axes)] = rec
    versions = {rec.get("package_version") for rec in records.values()} - {None}

    def label(row):
        return ", ".join(f"{k} {cell(k, row[k])}" for k in varying) or "the only task"

    table = _table([_sweep_label(k) for k in varying + result_cols],
                   [[cell(k, row[k]) for k in varying + result_cols] for row in rows],
                   f"One row per task, in grid order ({len(rows)} tasks; sweep.csv, where every column is; "
                   "columns empty in every row are left out)")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.6, 5.0), dpi=100)
    cmap = plt.get_cmap("viridis")
    drawn = 0
    for k, row in enumerate(rows):
        rec = records.get(tuple(row[a] for a in axes))
        if rec is None:
            continue
        res = rec["result"]
        cbr = (res.get("cbr") or {}).get("cbr_percent")
        ax.plot(res["depth_mm"], res["force_kN"], lw=1.0, color=cmap(k / max(1, len(rows) - 1)),
                label=f"{label(row)} (CBR {_fmt(cbr, '.1f', '%')})")
        drawn += 1
    ax.set_xlabel("penetration depth (mm)")
    ax.set_ylabel("penetration force (kN)")
    ax.set_title(f"sweep · {len(rows)} tasks", fontsize=9)
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(fontsize=6, loc="upper left", ncol=2 if drawn > 10 else 1)
    ax.set_xlim(0, 8.0)
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    curves = _figure_from_plot(fig, f"The force-depth curves of the {drawn} finished tasks overlaid (from tasks/)")
    status = [row["status"] for row in rows]
    header = _header(
        "Parameter sweep", f"{len(rows)} tasks · {status.count('ok')} finished · varying {', '.join(varying) or 'none'}",
        [("tasks", len(rows)), ("finished", status.count("ok")), ("failed", status.count("failed")),
         ("missing", status.count("missing")), ("varying", varying or "none"),
         ("package version", ", ".join(f"taichi_cbr {v}" for v in sorted(versions)) or "; ".join(comments)),
         ("results written", f"{_mtime(path)} (sweep.csv)"), ("folder", str(folder.resolve())), _built_row()])
    notes = [f"{label(row)}: {row.get('status')}: {row.get('error')}" for row in rows
             if row.get("status") != "ok" or row.get("error")]
    sections = [_section("Curves", curves, anchor="curves"),
                _section("Table", table, _notes(notes, "warning") if notes else None, anchor="table"),
                _section("Fixed parameters", _kv(fixed), _para("'default': the preset's default (porosity), paper "
                                                               "Table 3 per class (ball stiffness), the quasi-static "
                                                               "speed of the preset (speed)."), anchor="fixed"),
                _files_section(folder)]
    return {"header": header, "sections": sections, "notices": []}


# ----------------------------------------------------------------------------- diagnosis
def _record_page(folder: Path, path: Path | None = None) -> dict:
    """The page of a study record (:mod:`taichi_cbr.studies.study_record`; default ``diagnosis.json``)."""
    from taichi_cbr.studies.study_record import RecordError, check_record

    path = path or folder / "diagnosis.json"
    d = _read_json(path)
    try:
        check_record(d, path)
    except RecordError as exc:
        raise ReportError(str(exc)) from None
    notices: list[str] = []
    header = _header(d["title"], _text(d.get("subject", {})),
                     [("subject", d.get("subject", {})), ("package version", f"taichi_cbr {d.get('package_version')}"),
                      ("date", d.get("date")), ("folder", str(folder.resolve())), _built_row()])
    sections = [
        _section("Summary", _kv(d.get("summary", {}).items()), _notes(d.get("findings", []), "note"),
                 anchor="summary"),
        _section("Warnings", _notes(d["warnings"], "warning"), anchor="warnings") if d.get("warnings") else None,
        _section("Figures", *[_figure_from_file(folder, f["file"], f.get("caption", f["file"]), notices)
                              for f in d.get("figures", [])], anchor="figures") if d.get("figures") else None,
        _section("Tables", *[_table(t["columns"], t["rows"], t.get("caption", "")) for t in d.get("tables", [])],
                 anchor="tables") if d.get("tables") else None,
        _section("Parameters", _table(["parameter", "value"], _flatten(d.get("parameters", {}))),
                 anchor="parameters"),
        _files_section(folder),
    ]
    return {"header": header, "sections": [s for s in sections if s], "notices": notices}


# ----------------------------------------------------------------------------- the page
PAGES = {"diagnosis.json": _record_page, "calibration.json": _calibration_page,
         "validation.json": _validation_page, "sweep.csv": _sweep_page, "result.json": _run_page}


def build_report(out_dir) -> str:
    """The HTML of the report of ``out_dir`` (see the module docstring)."""
    import jinja2

    folder = Path(out_dir)
    if not folder.is_dir():
        raise ReportError(f"{folder}: no such folder")
    kind = next((name for name in KINDS if (folder / name).is_file()), None)
    record = None
    if kind is None:
        from taichi_cbr.studies.study_record import find_record

        record = find_record(folder)
    if kind is None and record is None:
        if any((folder / name).exists() for name in ("manifest.json", "tasks", "store", "trials", "specimens",
                                                      "forming_layer1.npz")):
            raise ReportError(f"{folder}: the command that writes into it has not finished (no {', '.join(KINDS)}): "
                              "run it again into the same folder to resume; it writes report.html at the end")
        raise ReportError(f"{folder}: no {', '.join(KINDS)} in it: not an output folder of taichi-cbr")
    page = PAGES[kind](folder) if kind is not None else _record_page(folder, record)
    env = jinja2.Environment(loader=jinja2.PackageLoader("taichi_cbr", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined)
    return env.get_template("report.html.j2").render(page=page, source=kind or record.name, version=__version__)


def write_report(out_dir) -> Path:
    """Write ``out_dir/report.html`` (atomically) and return its path."""
    text = build_report(out_dir)
    path = Path(out_dir) / REPORT_NAME

    def write(tmp):
        Path(tmp).write_text(text, encoding="utf-8")

    return write_atomically(path, write)
