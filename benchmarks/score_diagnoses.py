"""Score diagnoses against an answer key: the scores of the concealed-effect suite, for anyone's recordings.

    # one diagnosis per recording, each into its own folder named as the recording
    taichi-cbr diagnose --recording X.csv --specimen single-4.75 --preset fast --out OUT/X
    python benchmarks/score_diagnoses.py --key answer_key.json OUT [--json scores.json]

The answer key is a JSON object, recording name (the file name without .csv) -> its truth:
"none" (no effect), a candidate's name ("rolling"), two names ("rolling+wall_friction" or a list),
or "outside" (an effect none of the candidates is); an entry may be a dict {"truth": ...,
"group": "...", "beyond_scatter": true|false}. The diagnoses are the diagnosis.json files under
the given folders (or the files given): each is matched to a recording by its folder's name, else
by the stem of the first recording it diagnosed. Every recording of the key counts in every score:
one without a diagnosis is a miss. The rules: taichi_cbr/studies/scoring.py and docs/diagnosis.md
("Scoring a diagnosis").
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from taichi_cbr.studies.scoring import format_scores, read_answer_key, score_diagnoses  # noqa: E402


def _diagnosis_files(paths) -> list[str]:
    out = []
    for p in paths:
        if os.path.isdir(p):
            for root, _dirs, files in os.walk(p):
                out += [os.path.join(root, f) for f in files if f == "diagnosis.json"]
        elif os.path.isfile(p):
            out.append(p)
        else:
            raise FileNotFoundError(f"no such file or folder: {p}")
    return sorted(out)


def _recording_name(path: str, data: dict, key: dict) -> str:
    folder = os.path.basename(os.path.dirname(os.path.abspath(path)))
    if folder in key:
        return folder
    recordings = (data.get("recording") or {}).get("paths") or (data.get("subject") or {}).get("recordings") or []
    if recordings:
        stem = os.path.splitext(os.path.basename(recordings[0]))[0]
        if stem in key:
            return stem
    return folder


def load_diagnoses(paths, key: dict) -> dict:
    """``{recording name: diagnosis dict}`` from the diagnosis.json files under ``paths``."""
    out = {}
    for path in _diagnosis_files(paths):
        with open(path) as fh:
            data = json.load(fh)
        name = _recording_name(path, data, key)
        if name in out:
            raise ValueError(f"two diagnoses of recording {name!r} (the second: {path})")
        out[name] = data
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--key", required=True, help="the answer key (JSON: recording name -> truth)")
    ap.add_argument("diagnoses", nargs="+", help="diagnosis.json files or folders holding them")
    ap.add_argument("--json", help="also write the scores here")
    args = ap.parse_args(argv)
    try:
        with open(args.key) as fh:
            key = read_answer_key(json.load(fh))
        diagnoses = load_diagnoses(args.diagnoses, key)
        scores = score_diagnoses(key, diagnoses)
    except (OSError, ValueError) as exc:
        print(f"score_diagnoses: {exc}", file=sys.stderr)
        return 2
    print(format_scores(scores))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(scores, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
