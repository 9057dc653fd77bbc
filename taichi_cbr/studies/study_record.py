"""A study's result record: one JSON file the report page (:mod:`taichi_cbr.studies.report`) shows
without knowing the study.

A study writes its result with :func:`write_record` (the diagnosis: ``diagnosis.json``); ``data``
holds plain JSON values, only ``title`` is required::

    {"title": "Why does gradation one creep?",          # page title
     "subject": {"run": "runs/g1", "specimen": "gradation-one"},  # what was studied
     "summary": {"static fraction": 0.41, ...},         # key figures, label -> value
     "findings": ["the force falls by 59 % when ...", ...],  # conclusions, in order
     "warnings": ["one seed only", ...],
     "tables": [{"caption": "...", "columns": [...], "rows": [[...], ...]}],
     "figures": [{"file": "creep.png", "caption": "..."}],  # PNG/GIF files in the folder
     "parameters": {...}}                               # every input of the study

and any further fields of its own. The format, the package version, the date and ``made_with``
(package and dependency versions, CPU level) are added. ``taichi-cbr report DIR`` builds the page
of any record in DIR (:func:`find_record`), so a new study needs no page of its own.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

from taichi_cbr import __version__
from taichi_cbr.studies.errors import StudyError

__all__ = ["RECORD_FORMAT", "RecordError", "check_record", "write_record", "find_record"]

#: the format of a study record that names no format of its own
RECORD_FORMAT = "taichi_cbr.study-record/1"
_FIELDS = {"title": str, "subject": dict, "summary": dict, "findings": list, "warnings": list, "tables": list,
           "figures": list, "parameters": dict}


class RecordError(StudyError):
    """A study record with a missing field or a field of the wrong type (the message names it)."""


def check_record(d, where) -> None:
    """Raise :class:`RecordError` naming the field of ``d`` that is missing or of the wrong type."""
    if not isinstance(d, dict):
        raise RecordError(f"{where}: expected a dict")
    if "title" not in d:
        raise RecordError(f"{where}: missing field 'title'")
    for name, kind in _FIELDS.items():
        if name in d and not isinstance(d[name], kind):
            raise RecordError(f"{where}: field {name!r} must be a {kind.__name__}, got {type(d[name]).__name__}")
    for k, t in enumerate(d.get("tables", [])):
        if not isinstance(t, dict) or not isinstance(t.get("columns"), list) or not isinstance(t.get("rows"), list):
            raise RecordError(f"{where}: field 'tables[{k}]' must have a list 'columns' and a list 'rows'")
    for k, f in enumerate(d.get("figures", [])):
        if not isinstance(f, dict) or not isinstance(f.get("file"), str):
            raise RecordError(f"{where}: field 'figures[{k}]' must have a 'file' (a file name in the folder)")


def write_record(out_dir, name: str, data: dict, record_format: str = RECORD_FORMAT) -> Path:
    """Write the study record ``data`` as ``out_dir/name`` (atomically; module docstring) and return its path."""
    from taichi_cbr.io.files import write_json
    from taichi_cbr.io.provenance import provenance

    if not isinstance(data, dict):
        raise RecordError(f"{name}: expected a dict")
    record = {"format": record_format, "package_version": __version__,
              "date": _dt.datetime.now().isoformat(timespec="seconds"), "made_with": provenance(), **data}
    check_record(record, name)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / name, record, indent=2)
    return out / name


def find_record(folder) -> Path | None:
    """The first study record (format :data:`RECORD_FORMAT`) among the JSON files of ``folder``, or None."""
    for path in sorted(Path(folder).glob("*.json")):
        try:
            with open(path, encoding="utf-8") as fh:
                head = fh.read(200)
            if RECORD_FORMAT not in head:  # the format is the first field: no need to read a large file
                continue
            if json.loads(path.read_text()).get("format") == RECORD_FORMAT:
                return path
        except (OSError, ValueError, AttributeError):
            continue
    return None
