"""Command-line tool ``taichi-cbr``.

Each subcommand is registered by ``_add_<name>_parser(subparsers)`` and handled by
``_cmd_<name>(args) -> int``; :func:`build_parser` lists the registrations.  This
module must not import Taichi at module level: subcommands that need the engine
import it inside their handler, so ``taichi-cbr cbr`` runs without initialising Taichi.
"""

from __future__ import annotations

import argparse
import json
import sys

PROG = "taichi-cbr"

DESCRIPTION = """\
Virtual California Bearing Ratio (CBR) test of graded crushed stone with the
discrete element method (DEM) on Taichi: a specimen of spheres (D 150 mm, H 120 mm)
is formed in three compacted layers in a virtual mould, loaded with the surcharge
and penetrated by a 50 mm piston, giving a force-depth curve like a lab test.

The 'cbr' subcommand computes the CBR of a lab or virtual force-depth recording
(CSV: depth in mm, force in kN) per GB/T 50123-2019 or ASTM D1883, with the
seating correction of a concave-upward start."""


class _CLIError(Exception):
    """An error to report as ``taichi-cbr: error: <message>`` with exit status 2."""


# ---------------------------------------------------------------------------
# cbr
# ---------------------------------------------------------------------------


def _add_cbr_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "cbr",
        help="compute the CBR of a force-depth recording (CSV)",
        description=(
            "Compute the California Bearing Ratio of a force-depth recording: unit "
            "pressure on the 50 mm piston at the standard depths over the standard "
            "pressure x 100 (GB/T 50123-2019: 7000 / 10500 kPa at 2.5 / 5.0 mm; ASTM "
            "D1883: 6900 / 10300 kPa at 2.54 / 5.08 mm). The recording is a CSV file "
            "with a header naming a depth column (depth_mm, mm) and a force column "
            "(force_kN, kN); '#' lines are comments."
        ),
    )
    p.add_argument("recording", metavar="RECORDING.csv", help="force-depth recording (CSV)")
    p.add_argument(
        "--standard",
        choices=("gbt50123", "astm-d1883"),
        default="gbt50123",
        help="standard depths and pressures (default: gbt50123)",
    )
    p.add_argument(
        "--seating",
        choices=("auto", "on", "off"),
        default="auto",
        help="seating correction of a concave-upward start: auto (only when the curve "
        "needs it, default), on (any positive tangent offset), off",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    p.set_defaults(handler=_cmd_cbr)


def _fmt(value, spec: str, unit: str) -> str:
    return "n/a" if value is None else f"{value:{spec}} {unit}"


def _cmd_cbr(args) -> int:
    from .cbr import format_number, compute_cbr
    from .recording import read_recording

    try:
        rec = read_recording(args.recording)
        result = compute_cbr(rec.depth_mm, rec.force_kN, standard=args.standard, seating=args.seating)
    except ValueError as exc:  # RecordingError is a ValueError
        message = str(exc)
        if not message.startswith(str(args.recording)):
            message = f"{args.recording}: {message}"
        raise _CLIError(message) from None

    if args.json:
        out = result.to_dict()
        out["recording"] = rec.path
        print(json.dumps(out))
        return 0

    d1, d2 = result.depths_mm
    if result.seating_applied:
        seating = f"applied, offset {result.seating_offset_mm:.3f} mm"
    else:
        seating = "not applied (offset 0 mm)"
    lines = [
        f"CBR of {rec.path} ({result.standard})",
        f"  seating correction: {seating}",
        f"  at {format_number(d1)} mm: force {_fmt(result.force_2_5_kN, '.3f', 'kN')}, "
        f"pressure {_fmt(result.pressure_2_5_kPa, '.0f', 'kPa')}, "
        f"CBR {_fmt(result.cbr_2_5_percent, '.1f', '%')}",
        f"  at {format_number(d2)} mm: force {_fmt(result.force_5_0_kN, '.3f', 'kN')}, "
        f"pressure {_fmt(result.pressure_5_0_kPa, '.0f', 'kPa')}, "
        f"CBR {_fmt(result.cbr_5_0_percent, '.1f', '%')}",
        f"  CBR = {result.cbr_percent:.1f} % (governing depth {format_number(result.governing_depth_mm)} mm)",
    ]
    lines += [f"  note: {note}" for note in result.notes]
    print("\n".join(lines))
    return 0


# ---------------------------------------------------------------------------
# parser and entry point
# ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """The ``taichi-cbr`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_cbr_parser(subparsers)
    return parser


def main(argv=None) -> int:
    """Run ``taichi-cbr`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    Errors in the input print ``taichi-cbr: error: <message>`` to stderr and return 2.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return handler(args)
    except _CLIError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
