"""A run owns its output folder: a manifest first, stale outputs moved aside, the summary last.

:func:`claim_run_folder` is called before a run computes anything. It

1. checks that the folder can be made and written (:func:`check_out_dir`),
2. removes temporary files that an interrupted write left behind (``.curve.csv.x1y2z3ab.tmp``,
   ``specimen.npz.x1y2z3ab.tmp``, ``curve.png.x1y2z3ab.png``: the output names of
   :data:`OUTPUT_NAMES` with mkstemp's 8-character infix),
3. reads ``manifest.json``: a folder of the same configuration (same :func:`config_key`) is
   the same run, resumed (its layer checkpoints are reused by the forming stage); outputs of
   another configuration, or of a folder without a manifest, are moved into
   ``superseded/<their run id>/``, so nothing computed is lost and nothing stale stays beside
   the new files,
4. writes the manifest (``run_id``, ``config_key``, the configuration, the package version and
   one entry per attempt) before any other file.

Every output then carries the run id (result.json, the ``# run_id:`` comment of curve.csv,
the metadata of specimen.npz and of the layer checkpoints), and the readers of those files
(:func:`taichi_cbr.io.checkpoint.load_checkpoint`, :func:`taichi_cbr.lab.recording.read_recording`)
call :func:`foreign_file_warning`: a file whose run id differs from the manifest beside it is
reported. ``result.json`` is written last: its presence means a run of this configuration
finished.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from taichi_cbr.io.files import json_default, write_json

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "taichi_cbr.run/1"
SUPERSEDED = "superseded"
#: every file and folder a run writes (result.json among them: the last)
OUTPUT_NAMES = ("result.json", "curve.csv", "curve.png", "specimen.npz", "forming.gif", "penetration.gif",
                "specimen.png", "section_8mm.png", "steps.csv", "balls_final.csv", "balls_final.npz",
                "export.json", "vtk", "report.html", MANIFEST)
_LAYER = re.compile(r"^forming_layer\d+\.npz$")
_TEMP = re.compile(r"^\.?(?P<name>[^/]+?)\.[A-Za-z0-9_]{8}\.[A-Za-z0-9]+$")


class OutDirError(ValueError):
    """An output folder that cannot be used; the message names --out and the folder."""


def check_out_dir(path) -> Path:
    """Make sure ``path`` is, or can be made, a writable folder; returns it.

    Raises :class:`OutDirError` when it names a file, cannot be created or is not writable.
    Only the folder itself is created (no file is left in it).
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutDirError(f"--out {out} is a file, not a folder: give a folder for the outputs")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutDirError(f"--out {out}: cannot create the folder ({exc.strerror or exc}): give a writable "
                          "folder") from None
    try:
        fd, probe = tempfile.mkstemp(dir=out, prefix=".write-test.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutDirError(f"--out {out}: the folder is not writable ({exc.strerror or exc}): give a writable "
                          "folder") from None
    return out


def config_key(config: dict) -> str:
    """A short hash of a run's configuration (canonical JSON)."""
    text = json.dumps(config, sort_keys=True, default=json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _is_output(name: str) -> bool:
    return name in OUTPUT_NAMES or bool(_LAYER.match(name))


def _is_temp(name: str) -> bool:
    m = _TEMP.match(name)
    return bool(m) and _is_output(m.group("name"))


def read_manifest(folder) -> dict | None:
    """The manifest of a run folder, None when there is none (or it is unreadable)."""
    try:
        with open(Path(folder) / MANIFEST) as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == MANIFEST_FORMAT else None


@dataclass
class RunClaim:
    """What :func:`claim_run_folder` found and did."""

    out_dir: Path
    run_id: str
    config_key: str
    resumed: bool  # a manifest of the same configuration was there (an earlier attempt)
    attempt: int
    moved_aside: Path | None = None  # where the outputs of another configuration went
    moved: list = field(default_factory=list)
    removed_temporary: list = field(default_factory=list)

    def notes(self) -> list[str]:
        out = []
        if self.moved_aside is not None:
            out.append(f"the folder held the outputs of another run ({', '.join(self.moved)}): moved to "
                       f"{self.moved_aside}")
        if self.removed_temporary:
            out.append(f"removed {len(self.removed_temporary)} temporary file(s) of an interrupted write")
        return out


def claim_run_folder(out_dir, config: dict) -> RunClaim:
    """Take ``out_dir`` for a run of ``config`` (see the module docstring); returns the claim."""
    from taichi_cbr import __version__

    out = check_out_dir(out_dir)
    removed = []
    for entry in sorted(os.listdir(out)):
        if _is_temp(entry) and (out / entry).is_file():
            (out / entry).unlink()
            removed.append(entry)
    key = config_key(config)
    old = read_manifest(out)
    present = sorted(e for e in os.listdir(out) if _is_output(e))
    moved_aside, moved = None, []
    if old is not None and old.get("config_key") == key:
        run_id, attempts = old["run_id"], list(old.get("attempts", []))
    else:
        if present:
            old_id = old.get("run_id") if old else None
            moved_aside = out / SUPERSEDED / (old_id or time.strftime("unknown-%Y%m%d-%H%M%S"))
            n = 1
            base = moved_aside
            while moved_aside.exists():
                n += 1
                moved_aside = base.with_name(f"{base.name}-{n}")
            moved_aside.mkdir(parents=True)
            for entry in present:
                shutil.move(str(out / entry), str(moved_aside / entry))
            moved = present
        run_id, attempts = uuid.uuid4().hex[:12], []
    attempts.append({"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "pid": os.getpid(),
                     "package_version": __version__})
    manifest = {"format": MANIFEST_FORMAT, "run_id": run_id, "config_key": key, "package_version": __version__,
                "configuration": config, "attempts": attempts,
                "files": "every output carries this run_id; result.json is written last"}
    if moved_aside is not None:
        manifest["superseded"] = str(moved_aside.relative_to(out))
    write_json(out / MANIFEST, manifest, indent=2)
    return RunClaim(out, run_id, key, old is not None and old.get("config_key") == key, len(attempts),
                    moved_aside, moved, removed)


def foreign_file_warning(path, file_run_id) -> str | None:
    """A warning when ``path`` lies in a run folder whose manifest names another run than the
    file's ``file_run_id``; None when they agree, or there is no manifest or no run id."""
    if not file_run_id:
        return None
    manifest = read_manifest(Path(path).parent)
    if manifest is None or manifest.get("run_id") == file_run_id:
        return None
    return (f"{path} belongs to run {file_run_id}, but the folder's {MANIFEST} is of run {manifest.get('run_id')}: "
            "the folder mixes two runs; rerun into a fresh --out, or use the file knowing it is not that run's")
