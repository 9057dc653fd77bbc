"""Command-line tool ``taichi-cbr``.

Each subcommand is registered by ``_add_<name>_parser(subparsers)`` and handled by
``_cmd_<name>(args) -> int``; :func:`build_parser` lists the registrations.  This
module must not import Taichi at module level: subcommands that need the engine
import it inside their handler, so ``taichi-cbr cbr`` runs without initialising Taichi.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

from . import __version__
from .core import catalogue
from .core.declarations import declarations
from .lab.params import DEFAULT_CONTACT_MODEL, MicroParameters

#: the micro-parameters' declarations and defaults (the help texts' defaults come from here; read
#: from the fields: an instance would load the contact laws, and Taichi)
MICRO = declarations(MicroParameters)
MICRO_DEFAULT = {name: field.default for name, field in MicroParameters.__dataclass_fields__.items()}


def _g(value: float) -> str:
    """A number as help texts write it: 0.5, 2700, 1e10."""
    return f"{value:g}".replace("e+", "e")

PROG = "taichi-cbr"

# default target porosity of a user's gradation file: about what the built-in gradations
# take with the full-size presets' dense forming (docs/porosities.md)
CUSTOM_GRADATION_POROSITY = 0.41

DESCRIPTION = """\
Virtual California Bearing Ratio (CBR) test of graded crushed stone with the
discrete element method (DEM) on Taichi: a specimen of spheres (D 150 mm, H 120 mm)
is formed in three compacted layers in a virtual mould, loaded with the surcharge
and penetrated by a 50 mm piston, giving a force-depth curve like a lab test.

'run' runs the virtual test and writes the curve, the CBR value and pictures (and, with
--export vtk, ParaView time series and pandas tables); 'cbr' computes the CBR of a lab or
virtual force-depth recording (CSV: depth in mm, force in kN) per GB/T 50123-2019 or ASTM
D1883, with the seating correction of a concave-upward start; 'calibrate' fits a
micro-parameter (ball stiffness by default) to lab penetration curves and 'validate' checks
calibrated parameters against a lab curve (the paper's section 4.2); 'diagnose' locates where
a simulation and a recording differ and names the physics left out; 'sweep' runs a grid of
virtual tests on a process pool or a Dask cluster; 'render' draws a saved specimen and
'export' writes it for ParaView and pandas; 'parameters' lists every parameter that
--set NAME=VALUE accepts (the contact model is chosen with --contact-model: linear, the
paper's, rolling, hertz or a composition such as hertz+rolling). Every command that writes results into --out also writes
report.html there, one self-contained page; 'report' rebuilds it. 'taichi-cbr COMMAND --help'
describes each command; the repository's README and docs/ describe presets, limits and
validation."""


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends "(default: X)" only where it says something: not for None, False or an empty
    list, nor where the help text already states its default."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or action.default == [] \
                or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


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
            "pressure on the piston at the standard depths over the standard "
            "pressure x 100 (GB/T 50123-2019: 50 mm piston, 7000 / 10500 kPa at 2.5 / 5.0 mm; ASTM "
            "D1883: 3 in^2 piston (49.64 mm), 6900 / 10300 kPa at 2.54 / 5.08 mm). The recording is a CSV file "
            "with a header naming a depth column (depth_mm, Depth (in), ...) and a force column "
            "(force_kN, force_N, Force (lbf), ...); '#' lines are comments. Units: depth mm or in, "
            "force N, kN, kgf or lbf, from the header or --depth-unit / --force-unit; a column "
            "without a unit is read as mm / kN unless that is implausible (depths ending below 0.5 "
            "are inches, forces giving a CBR above 1000 %% are newtons), and the output says so."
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
    p.add_argument("--piston-diameter", type=float, default=None, metavar="MM",
                   help="diameter of the piston the force was measured on, mm, 10-200 (default: the standard's, "
                        "50 mm for gbt50123, 49.64 mm = 3 in^2 for astm-d1883)")
    p.add_argument("--force-unit", metavar="UNIT", default=None,
                   help="unit of the force column: N, kN, kgf or lbf (default: the header's, else kN "
                        "unless implausible)")
    p.add_argument("--depth-unit", metavar="UNIT", default=None,
                   help="unit of the depth column: mm or in (default: the header's, else mm unless implausible)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    p.set_defaults(handler=_cmd_cbr)


def _fmt(value, spec: str, unit: str) -> str:
    return "n/a" if value is None else f"{value:{spec}} {unit}"


def _cmd_cbr(args) -> int:
    from taichi_cbr.lab.cbr import format_number, compute_cbr
    from taichi_cbr.lab.recording import read_recording

    from taichi_cbr.core.units import IMPLAUSIBLE_CBR_PERCENT

    try:
        rec = read_recording(args.recording, force_unit=args.force_unit, depth_unit=args.depth_unit)
        result = compute_cbr(rec.depth_mm, rec.force_kN, standard=args.standard, seating=args.seating,
                             piston_diameter_mm=args.piston_diameter)
    except ValueError as exc:  # RecordingError is a ValueError
        message = str(exc)
        if message.startswith("piston diameter"):
            raise _CLIError(f"--piston-diameter: {message}") from None
        if "the curve ends at" in message and "CBR needs" in message:
            u = rec.units
            message += (f" (depths read as {u['depth']}, {'from the header' if u['depth_source'] == 'header' else u['depth_source']}"
                        f" {rec.source_columns[0]!r}; if they are {'mm' if u['depth'] == 'in' else 'inches'}, give "
                        f"--depth-unit {'mm' if u['depth'] == 'in' else 'in'})")
        if not message.startswith(str(args.recording)):
            message = f"{args.recording}: {message}"
        raise _CLIError(message) from None
    notes = list(rec.notes) + list(result.notes)
    if result.cbr_percent > IMPLAUSIBLE_CBR_PERCENT:
        u = rec.units
        warning = (f"CBR {result.cbr_percent:.1f} % is above {IMPLAUSIBLE_CBR_PERCENT:g} %, beyond any soil or crushed "
                   f"stone: check the force unit (read as {u['force']}, {u['force_source']}); give --force-unit N if "
                   "the forces are newtons")
        notes.append(warning)
        print(f"{PROG}: warning: {warning}", file=sys.stderr)

    from taichi_cbr.lab.segments import measure_lines, measures_of

    segments = measures_of(["push"] + [seg.kind for seg in rec.segments], rec.segment_rows())
    for m, seg in zip(segments, rec.segments):
        m["label"] = seg.label
    if args.json:
        from taichi_cbr.io.files import finite_for_json

        out = result.to_dict()
        out["notes"] = notes
        out["recording"] = rec.path
        out["units"] = dict(rec.units)
        out["segments"] = finite_for_json(segments)
        print(json.dumps(out, allow_nan=False))
        return 0

    d1, d2 = result.depths_mm
    if result.seating_applied:
        seating = f"applied, offset {result.seating_offset_mm:.3f} mm"
    else:
        seating = "not applied (offset 0 mm)"
    lines = [
        f"CBR of {rec.path} ({result.standard}, piston {result.piston_diameter_mm:.2f} mm, "
        f"{result.piston_area_mm2:.0f} mm^2)",
        f"  seating correction: {seating}",
        f"  at {format_number(d1)} mm: force {_fmt(result.force_2_5_kN, '.3f', 'kN')}, "
        f"pressure {_fmt(result.pressure_2_5_kPa, '.0f', 'kPa')}, "
        f"CBR {_fmt(result.cbr_2_5_percent, '.1f', '%')}",
        f"  at {format_number(d2)} mm: force {_fmt(result.force_5_0_kN, '.3f', 'kN')}, "
        f"pressure {_fmt(result.pressure_5_0_kPa, '.0f', 'kPa')}, "
        f"CBR {_fmt(result.cbr_5_0_percent, '.1f', '%')}",
        f"  CBR = {result.cbr_percent:.1f} % (governing depth {format_number(result.governing_depth_mm)} mm)",
    ]
    if segments:
        lines.append(f"  after the first push (segment {rec.first_label}, the CBR's):")
        lines += ["    " + line for line in measure_lines(segments)]
    lines += [f"  note: {note}" for note in notes]
    print("\n".join(lines))
    return 0


# ---------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------


def _speed_m_s(args) -> float | None:
    """--speed [mm/s] in m/s; None (not given) = the quasi-static default of PenetrationConfig."""
    return None if args.speed is None else args.speed * 1e-3


def _threads(text: str):
    """``--threads``: "auto" (None) or a whole number >= 1."""
    if text == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be 'auto' or a whole number >= 1, got {text!r}")
    return value


def _add_physics_args(p) -> None:
    """--contact-model and --set NAME=VALUE (the parameter registry, ``taichi-cbr parameters``)."""
    p.add_argument("--contact-model", choices=catalogue.contact_models(), default=None,
                   help="contact model: rolling (linear + rolling resistance, mu_r 0.15: the crushed-stone "
                        "default), linear (the paper's), hertz (Hertz-Mindlin), or a normal law + the rolling law "
                        f"(hertz+rolling); default {DEFAULT_CONTACT_MODEL}")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="settings",
                   help="set any registered parameter, e.g. --set rolling_friction=0.2 (repeatable; "
                        "'taichi-cbr parameters' lists names, units and ranges)")


def _physics(args, params):
    """``params`` with --contact-model and --set applied (ValueError with the name and range)."""
    from taichi_cbr.lab import registry

    parsed = registry.parse_settings(args.settings)
    for flag, attr, field in RUN_MICRO_FLAGS:  # one parameter, two values: say which, run neither
        if getattr(args, attr, None) is not None and field in parsed:
            raise ValueError(f"{flag} {getattr(args, attr):g} and --set {field}={parsed[field]!r} both set {field}: "
                             f"give one of them")
    groups = registry.split_by_group(parsed)
    settings = {k: v for group, values in groups.items() if group == "micro" or group.startswith("contact:")
                for k, v in values.items()}
    if args.contact_model is not None:
        if "contact_model" in settings and settings["contact_model"] != args.contact_model:
            raise ValueError(f"--contact-model {args.contact_model} and --set contact_model="
                             f"{settings['contact_model']} disagree")
        settings = {"contact_model": args.contact_model, **settings}
    return registry.micro_parameters(settings, params)


def _settings_protocol(args):
    """The preset's FormingProtocol with the forming options of --set (calibrate, validate: the
    crushing parameters, which these commands do not apply, are refused)."""
    from taichi_cbr.lab import registry

    settings = registry.parse_settings(args.settings)
    crushing = registry.split_by_group(settings).get("crushing")
    if crushing:
        raise ValueError(f"{next(iter(crushing))}: crushing parameters apply to 'run' and 'sweep', not here")
    return registry.forming_protocol(settings, args.preset)


def _add_run_parser(subparsers) -> None:
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS  # pure numpy, cheap

    p = subparsers.add_parser(
        "run",
        help="run a virtual CBR test (form a specimen, surcharge, penetrate to 8 mm)",
        description=(
            "Run the virtual CBR test of the paper: the gradation gives the number of balls per "
            "size class (eq. 11-17); the specimen is formed in three layers (gravity, vibration at "
            "5 Hz if asked, plate compaction by servo to 40/80/120 mm at most 0.85 MPa); the 5 kg surcharge "
            "ring rests on the specimen as a dead weight; the 50 mm indenter penetrates 8 mm at constant speed. Writes "
            "curve.csv, result.json, curve.png, specimen.npz (and snapshots) into --out."
        ),
        formatter_class=_HelpFormatter,
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--specimen", default="gradation-one", choices=NAMED_SPECIMENS,
                     help="built-in specimen: the paper's Table 1 gradations or a single size class")
    src.add_argument("--gradation-file", metavar="FILE",
                     help="your own gradation: TOML/JSON (name, sieve_mm, passing_percent) or CSV (sieve_mm,passing_percent)")
    src.add_argument("--specimen-file", metavar="CHECKPOINT",
                     help="reuse a formed specimen (specimen.npz of an earlier run): penetration only")
    p.add_argument("--preset", default=None, choices=("paper", "fast", "tiny"),
                   help="forming protocol: paper (unscaled masses), fast (mass scaling x10), "
                        "tiny (half-diameter mould, about a minute; not a prediction); default fast")
    p.add_argument("--seed", type=int, default=None, help="random seed of particle sizes and placement (default 1)")
    p.add_argument("--out", default="runs/cbr", help="output folder")
    p.add_argument("--replicates", type=int, default=1, metavar="N",
                   help="parallel specimens: the test on seeds SEED .. SEED+N-1 side by side (the local pool or "
                        "--scheduler), each in its own folder under --out, combined as the standard asks (3: the "
                        "mean, or the mean of two when C_v > 12 %%; result.json at the top of --out)")
    # forming options: fields of FormingProtocol (lab/specimen.py), validated there
    forming = p.add_argument_group("forming options (override the preset's FormingProtocol)")
    forming.add_argument("--forming-friction", type=float, default=None, metavar="MU",
                         help="ball friction while the layers are generated, settled, vibrated and compacted "
                              "(0: lubricated, dense forming); the run's --friction is restored before the "
                              "surcharge (default: the preset's: 0 for paper and fast, with linear spheres while "
                              "forming; --friction throughout for tiny)")
    forming.add_argument("--compaction", default=None, metavar="stress|height",
                         help="stress: servo plate to each layer's height with the stress capped at 0.85 MPa (the "
                              "preset's default); height: plate driven to each layer's height, the stress recorded, "
                              "no cap")
    forming.add_argument("--vibration-cycles", type=int, default=None, metavar="N",
                         help="vibration cycles per direction at 5 Hz before each layer's compaction (default: the "
                              "preset's, 0; the paper's protocol as written has 2)")
    p.add_argument("--porosity", type=float,
                   help="target porosity of the specimen, the input of eq. 17 (default: the specimen's own for the "
                        "preset, see docs/porosities.md)")
    p.add_argument("--stiffness", type=float, metavar="N_PER_M",
                   help="ball normal = shear stiffness for every class (default: paper Table 3 per class)")
    # micro-parameters default to None so that a value the user gives is known as given, even when it
    # equals the default (with --specimen-file the specimen's own values are the defaults)
    p.add_argument("--friction", type=float, default=None,
                   help=f"ball friction coefficient (default: {_g(MICRO_DEFAULT['ball_friction'])}, or the specimen file's)")
    p.add_argument("--wall-stiffness", type=float, default=None, metavar="N_PER_M",
                   help=f"wall kn = ks (default: {_g(MICRO_DEFAULT['wall_stiffness_N_per_m'])}, or the specimen file's)")
    p.add_argument("--wall-friction", type=float, default=None,
                   help=f"wall friction coefficient (default: {_g(MICRO_DEFAULT['wall_friction'])}, or the specimen file's)")
    p.add_argument("--density", type=float, default=None, metavar="KG_PER_M3",
                   help=f"particle density (default: {_g(MICRO_DEFAULT['density_kg_m3'])}; a specimen file keeps its own)")
    p.add_argument("--speed", type=float, default=None, metavar="MM_PER_S",
                   help="indenter penetration speed in mm/s (default: quasi-static, 60 mm/s x sqrt(2700 / "
                        "particle density): 60 mm/s with the paper preset, 19 mm/s with fast's mass scaling x10, 6 mm/s "
                        "with tiny's x100; "
                        "the paper's 2 mm/min = 0.033 mm/s is accepted but very slow)")
    p.add_argument("--surcharge-mass", type=float, default=5.0, metavar="KG", help="mass of the surcharge load blocks")
    p.add_argument("--segment", action="append", default=[], metavar="KIND[:VALUE]...", dest="segments",
                   help="a protocol segment after the 8 mm push and its hold, in order (repeatable): hold:0.05s "
                        "(piston still), unload (piston up until contact is lost; unload:0.1kN to a force), reload "
                        "(back to the depth the unload started from; reload:10mm on), push:10mm:20mm/s (on, at "
                        "another speed); speeds default to --speed. The CBR is read from the first push only; "
                        "curve.csv and result.json carry the segments (README, docs/outputs.md)")
    p.add_argument("--standard", choices=("gbt50123", "astm-d1883"), default="gbt50123",
                   help="standard depths and pressures of the CBR value")
    p.add_argument("--no-snapshots", action="store_true", help="do not render PNG stills and GIF animations")
    p.add_argument("--snapshot-interval", type=float, default=0.02, metavar="S",
                   help="simulated seconds between animation frames")
    p.add_argument("--frame-size", default="800x600", metavar="WxH", help="size of stills and animation frames, pixels")
    p.add_argument("--threads", type=_threads, default="auto", metavar="auto|N",
                   help="CPU threads: auto (default) steps on a team of all cores while other processes leave them "
                        "free and on one thread while they use a core (read every 0.5 s as it runs); N fixes the team size")
    p.add_argument("--arch", choices=("cpu", "cuda"), default="cpu", help="Taichi backend")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--yes", action="store_true",
                   help="run even when the estimate (printed before the run) exceeds 1 hour of wall time or half "
                        "of this machine's memory")
    p.add_argument("--export", choices=("vtk", "tables"), default=None,
                   help="also write, at the snapshot interval, VTK time series for ParaView (vtk/*.pvd: balls, "
                        "contact force chains, walls) and the tables steps.csv, balls_final.csv/.npz; "
                        "'tables' writes the tables only")
    _add_physics_args(p)
    _add_crushing_args(p)
    _add_executor_args(p)
    p.set_defaults(handler=_cmd_run)


def _add_crushing_args(p) -> None:
    """--crushing-sigma0 (turns crushing on) and --crushing-weibull-m; the other crushing
    parameters keep the defaults of taichi_cbr.engine.crushing.CrushingConfig, whose fields are
    declared there with their units and ranges."""
    from taichi_cbr.core.declarations import declarations
    from taichi_cbr.engine.crushing import CrushingConfig  # numpy only

    spec = declarations(CrushingConfig)
    default = CrushingConfig()
    p.add_argument("--crushing-sigma0", type=float, default=None, metavar="PA",
                   help=f"crush balls during the penetration (None: no crushing): characteristic strength "
                        f"sigma0, {spec['sigma0_Pa'].allowed()}, of balls of {default.reference_diameter_m * 1e3:g} "
                        f"mm; a ball breaks into 4 when the octahedral shear stress of its contact forces exceeds "
                        f"its Weibull strength (see taichi_cbr.engine.crushing)")
    p.add_argument("--crushing-weibull-m", type=float, default=default.weibull_modulus, metavar="M",
                   help=f"Weibull modulus of the ball strengths, {spec['weibull_modulus'].allowed()} "
                        f"(with --crushing-sigma0)")


def _crushing_from_args(args, seed: int):
    """The CrushingConfig of --crushing-sigma0 / --crushing-weibull-m and the crushing names of
    --set (None without any of them)."""
    from taichi_cbr.lab import registry

    settings = registry.parse_settings(args.settings)
    base = None
    if args.crushing_sigma0 is not None:
        from taichi_cbr.engine.crushing import CrushingConfig

        base = CrushingConfig(sigma0_Pa=args.crushing_sigma0, weibull_modulus=args.crushing_weibull_m)
    return registry.crushing_config(settings, base, seed)


def _frame_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise _CLIError(f"--frame-size must look like 800x600 (width x height in pixels), got {text!r}") from None
    return w, h


def _forming_protocol(args):
    """The preset's FormingProtocol with the forming options given on the command line."""
    from taichi_cbr.lab.specimen import get_protocol

    from taichi_cbr.lab import registry

    overrides = {name: value for name, value in (("forming_friction", args.forming_friction),
                                                 ("compaction", args.compaction),
                                                 ("vibration_cycles", args.vibration_cycles)) if value is not None}
    settings = registry.split_by_group(registry.parse_settings(args.settings)).get("forming", {})
    twice = sorted(set(overrides) & set(settings))
    if twice:
        raise ValueError(f"{twice[0]} is given both as --{twice[0].replace('_', '-')} and with --set")
    overrides.update(settings)
    if overrides and args.specimen_file:
        flags = ", ".join("--" + name.replace("_", "-") for name in overrides)
        raise ValueError(f"{flags}: forming options do not apply to a --specimen-file (it is formed already)")
    return get_protocol(args.preset, **overrides)


# allowed ranges of the run's plain numbers that are not micro-parameters (those are declared in the
# parameter registry and checked by MicroParameters): (flag, attribute, low, high, low_open, unit)
RUN_RANGES = (
    ("--speed", "speed", 0.0, math.inf, True, "mm/s"),  # its upper bound depends on the time step (lab/estimate.py)
    ("--surcharge-mass", "surcharge_mass", 0.0, 50.0, False, "kg"),
    ("--snapshot-interval", "snapshot_interval", 0.0, 10.0, True, "s"),
    ("--threads", "threads", 1, 1024, False, ""),
    ("--seed", "seed", 0, 2**63 - 1, False, ""),
    ("--replicates", "replicates", 1, 10, False, ""),
)


def _check_out_dir(path) -> None:
    """--out is, or can be made, a writable folder (an OutDirError, a ValueError, names it)."""
    from taichi_cbr.io.run_folder import check_out_dir

    check_out_dir(path)


def _check_run_ranges(args) -> None:
    """Refuse a run value outside its range (named, with the range) before anything runs."""
    for flag, attr, lo, hi, low_open, unit in RUN_RANGES:
        value = getattr(args, attr, None)
        if value is None:
            continue
        ok = math.isfinite(value) and (lo < value if low_open else lo <= value) and value <= hi
        if not ok:
            bracket = "(" if low_open else "["
            u = f" {unit}" if unit else ""
            allowed = f"> {lo:g}{u}" if math.isinf(hi) else f"in {bracket}{lo:g}, {hi:g}]{u}"
            raise _CLIError(f"{flag} must be {allowed}, got {value:g}")
    w, h = _frame_size(args.frame_size)
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise _CLIError(f"--frame-size must be between 16x16 and 8192x8192 pixels, got {args.frame_size}")


# the micro-parameters with a flag of their own: (flag, attribute, MicroParameters field); a flag
# that is not the field's name is one of its declared aliases, and says the field's name when used
RUN_MICRO_FLAGS = tuple((f"--{alias.replace('_', '-')}", alias, field) for alias, field in (
    ("stiffness", "ball_stiffness_N_per_m"), ("friction", "ball_friction"),
    ("wall_stiffness", "wall_stiffness_N_per_m"), ("wall_friction", "wall_friction"), ("density", "density_kg_m3")))
assert all(attr == field or attr in MICRO[field].aliases for _, attr, field in RUN_MICRO_FLAGS)


def _micro_flags(args) -> dict:
    """The micro-parameters given with their flags, by field (each flag that is an alias is noted:
    :func:`main` says the field's name on stderr when the command is done)."""
    from taichi_cbr.lab import registry

    given = {}
    for flag, attr, field in RUN_MICRO_FLAGS:
        if getattr(args, attr, None) is not None:
            if attr != field:
                registry.say_alias(flag, field)
            given[field] = getattr(args, attr)
    return given


def _segments(texts) -> tuple:
    """The segments of --segment, checked in order after the 8 mm push (ValueError naming the flag)."""
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.segments import check_sequence, parse_segment

    try:
        return check_sequence([parse_segment(text) for text in texts], PenetrationConfig().max_depth_mm)
    except ValueError as exc:
        raise ValueError(f"--segment {exc}") from None


def _cmd_run(args) -> int:
    import warnings

    from taichi_cbr.lab.gradation import SpecimenSpec, load_gradation, named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig

    _check_run_ranges(args)
    if args.specimen_file and args.replicates > 1:
        raise _CLIError("--replicates forms a specimen per seed: it does not apply to --specimen-file (one formed "
                        "specimen); drop --replicates, or form the specimens with --specimen")
    if args.specimen_file:
        for flag, attr in (("--preset", "preset"), ("--seed", "seed"), ("--porosity", "porosity")):
            if getattr(args, attr) is not None:
                raise _CLIError(f"{flag} does not apply to --specimen-file: the specimen is formed already (its "
                                f"{attr} is in the file); drop {flag}, or form a new specimen with --specimen")
    args.preset = args.preset or "fast"
    args.seed = 1 if args.seed is None else args.seed
    given = _micro_flags(args)
    try:
        if args.specimen_file:
            spec = None
        elif args.gradation_file:
            try:
                gradation = load_gradation(args.gradation_file)
            except ValueError as exc:
                raise ValueError(f"--gradation-file {exc}") from None
            spec = SpecimenSpec(name=gradation.name, gradation=gradation,
                                porosity=args.porosity if args.porosity is not None else CUSTOM_GRADATION_POROSITY)
        else:
            from taichi_cbr.lab.specimen import default_porosity

            porosity = args.porosity if args.porosity is not None else default_porosity(args.specimen, args.preset)
            spec = named_specimen(args.specimen, porosity=porosity)
        from taichi_cbr.lab import registry

        params = _physics(args, MicroParameters(**given))
        groups = registry.split_by_group(registry.parse_settings(args.settings))
        given_names = set(given) | {name for group, values in groups.items() if group == "micro"
                                    or group.startswith("contact:") for name in values} | (
            {"contact_model"} if args.contact_model is not None else set())  # the micro-parameters given
        if spec is not None and params.density_kg_m3 != spec.density_kg_m3:
            from dataclasses import replace

            spec = replace(spec, density_kg_m3=params.density_kg_m3)
        speed = _speed_m_s(args)
        if speed is not None and speed < 1e-3:
            warnings.warn(f"penetration speed {args.speed} mm/s: quasi-static but costly "
                          f"(~{8e-3 / speed:.0f} s of simulated time, millions of steps)", stacklevel=1)
        penetration = PenetrationConfig(speed_m_s=speed, surcharge_mass_kg=args.surcharge_mass,
                                        segments=_segments(args.segments))
        protocol = _forming_protocol(args)
        crushing = _crushing_from_args(args, args.seed)
        estimate = _estimate_run(args, spec, params, penetration, protocol)
        from taichi_cbr.io.run_folder import check_out_dir

        check_out_dir(args.out)
    except ValueError as exc:
        raise _CLIError(str(exc)) from None
    from taichi_cbr.io.checkpoint import CheckpointError
    from taichi_cbr.lab.specimen import FormingError
    from taichi_cbr.lab.virtual_test import run_virtual_cbr, summary_lines

    if args.replicates > 1:
        return _run_parallel_specimens(args, spec, protocol, params, given_names, penetration, estimate)
    try:
        outcome = run_virtual_cbr(spec, preset=protocol, params=params, params_given=given_names, seed=args.seed,
                                  out_dir=args.out,
                                  penetration=penetration, specimen_file=args.specimen_file,
                                  snapshots=not args.no_snapshots, snapshot_interval_s=args.snapshot_interval,
                                  frame_size=_frame_size(args.frame_size),
                                  standard=args.standard, progress=not args.quiet, arch=args.arch,
                                  threads=args.threads, export=args.export, crushing=crushing,
                                  estimate=estimate.to_dict())
    except (FormingError, CheckpointError, ValueError) as exc:
        raise _CLIError(str(exc)) from None
    print("\n".join(summary_lines(outcome)))
    _write_report(args.out)
    return 0


def _run_parallel_specimens(args, spec, protocol, params, given_names, penetration, estimate) -> int:
    """``run --replicates N``: N seeds side by side, combined (taichi_cbr.studies.replicate_runs)."""
    from taichi_cbr.lab.specimen import FormingError
    from taichi_cbr.studies.executor import ExecutorError, get_executor
    from taichi_cbr.studies.replicate_runs import run_parallel_specimens, specimen_folder, summary_lines

    seeds = [args.seed + k for k in range(args.replicates)]
    common = dict(preset=protocol, params=params, params_given=given_names, penetration=penetration,
                  snapshots=not args.no_snapshots, snapshot_interval_s=args.snapshot_interval,
                  frame_size=_frame_size(args.frame_size), arch=args.arch, threads=args.threads,
                  export=args.export, estimate=estimate.to_dict())

    def run_kwargs(seed: int) -> dict:  # the crushing strengths follow each specimen's seed, as in a single run
        return {**common, "crushing": _crushing_from_args(args, seed)}

    try:
        executor = get_executor(args.scheduler, args.workers, arch=args.arch, threads_per_task=None)
    except ExecutorError as exc:
        raise _CLIError(str(exc)) from None
    print(f"{args.replicates} parallel specimens: about {estimate.wall_time_s / 60:.1f} min each on 2 cores, "
          f"{min(args.replicates, executor.n_workers)} at a time", flush=True)
    try:
        with executor:
            result = run_parallel_specimens(spec, seeds, args.out, executor=executor, standard=args.standard,
                                            run_kwargs=run_kwargs, progress=(lambda line: None) if args.quiet
                                            else (lambda line: print(line, flush=True)))
    except (FormingError, ValueError) as exc:
        raise _CLIError(str(exc)) from None
    print("\n".join(summary_lines(result)))
    from taichi_cbr.studies.report import write_report

    for k, seed in enumerate(seeds):
        write_report(specimen_folder(args.out, k, seed))
    _write_report(args.out)
    return 0


def _estimate_run(args, spec, params, penetration, protocol):
    """Estimate the run's cost, print it, and refuse what cannot (or may not without --yes) run."""
    from taichi_cbr.lab.estimate import check_run, estimate_penetration, estimate_run

    if spec is not None:
        est = estimate_run(spec, protocol, params, penetration)
    else:
        from taichi_cbr.io.checkpoint import load_checkpoint
        from taichi_cbr.lab.specimen import FormingProtocol

        from taichi_cbr.lab.virtual_test import _check_formed_specimen

        from taichi_cbr.io.checkpoint import CheckpointError

        try:
            snap, meta = load_checkpoint(args.specimen_file)
        except CheckpointError as exc:
            raise CheckpointError(f"--specimen-file {exc}") from None
        _check_formed_specimen(args.specimen_file, meta)
        protocol = FormingProtocol(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["protocol"].items()})
        est = estimate_penetration(snap, protocol, penetration, params, ball_stiffness_N_per_m=args.stiffness)
    print(est.summary(), flush=True)
    check_run(est, yes=args.yes)
    return est


# ---------------------------------------------------------------------------
# render
# ---------------------------------------------------------------------------


def _add_render_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a saved specimen checkpoint to PNG (iso view and vertical section)",
        description="Render specimen.npz (or any checkpoint) off-screen: specimen.png and section.png.",
    )
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="checkpoint file (.npz) written by 'taichi-cbr run'")
    p.add_argument("--out", default=".", help="output folder")
    p.add_argument("--color-by", default="size_class", choices=("size_class", "speed", "contact_force"),
                   help="ball colour")
    p.add_argument("--size", default="800x600", help="frame size WIDTHxHEIGHT in pixels")
    p.set_defaults(handler=_cmd_render)


def _cmd_render(args) -> int:
    from taichi_cbr.io.checkpoint import CheckpointError, load_checkpoint
    from taichi_cbr.io.render import RenderingUnavailable, RenderOptions, render_checkpoint

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
        if not (16 <= w <= 8192 and 16 <= h <= 8192):
            raise ValueError(f"--size must be between 16x16 and 8192x8192 pixels, got {args.size}")
        options = RenderOptions(window_size=(w, h), color_by=args.color_by)
        _check_out_dir(args.out)
        snap, _ = load_checkpoint(args.checkpoint)
        paths = render_checkpoint(snap, args.out, options)
    except (ValueError, CheckpointError, RenderingUnavailable) as exc:
        raise _CLIError(str(exc)) from None
    for path in paths:
        print(path)
    return 0


# ---------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------


def _add_export_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="export a saved checkpoint for ParaView (VTK) and pandas/NumPy (CSV, npz)",
        description=(
            "Export a checkpoint (specimen.npz of 'taichi-cbr run'): vtk/checkpoint.pvd (balls, contact force "
            "chains, walls as .vtp files), balls_checkpoint.csv / .npz (per-ball state) and "
            "export_checkpoint.json (package version, checkpoint metadata). See taichi_cbr.io.export for the arrays."
        ),
    )
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="checkpoint file (.npz) written by 'taichi-cbr run'")
    p.add_argument("--out", default=".", help="output folder")
    p.set_defaults(handler=_cmd_export)


def _cmd_export(args) -> int:
    from pathlib import Path

    from taichi_cbr.io.checkpoint import CheckpointError, load_checkpoint
    from taichi_cbr.io.export import export_snapshot

    try:
        _check_out_dir(args.out)
        snap, meta = load_checkpoint(args.checkpoint)
        ex = export_snapshot(snap, args.out, metadata={"checkpoint": str(Path(args.checkpoint)), **meta})
    except (ValueError, CheckpointError, OSError) as exc:
        raise _CLIError(str(exc)) from None
    for path in ex.finish():
        print(path)
    for name in ex.tables:
        print(Path(args.out) / name)
    print(ex.index_path)
    return 0


# ---------------------------------------------------------------------------
# calibrate / validate / sweep (taichi_cbr.studies.calibration, taichi_cbr.studies.sweep)
# ---------------------------------------------------------------------------


def _add_executor_args(p) -> None:
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the simulations on a Dask cluster (tcp://host:8786; default: $DASK_SCHEDULER_ADDRESS, "
                        "else a local process pool); needs pip install 'taichi_cbr[cluster]'")
    p.add_argument("--workers", type=int, default=None,
                   help="local pool size (default: CPU cores); 0 runs the simulations in this process")


def _add_specimen_args(p, default: str | None) -> None:
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS  # pure numpy, cheap

    src = p.add_mutually_exclusive_group()
    src.add_argument("--specimen", default=default, choices=NAMED_SPECIMENS, help="built-in specimen")
    src.add_argument("--gradation-file", metavar="FILE", help="your own gradation (TOML/JSON/CSV, see 'run')")
    p.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"), help="forming protocol")
    p.add_argument("--porosity", type=float, help="target porosity (default: the specimen's own for the preset)")


def _add_store_arg(p) -> None:
    p.add_argument("--store", "--cache", metavar="DIR", dest="store",
                   help="the run store: formed specimens and simulations, keyed by every input and kept so that "
                        "a rerun resumes; commands pointed at the same store share what they have in common "
                        "(default OUT/store)")


def _add_lab_args(p) -> None:
    p.add_argument("--recording", action="append", required=True, metavar="CSV",
                   help="lab recording (depth_mm, force_kN; typically every 0.5 mm); repeat for replicates, "
                        "which are averaged and their spread reported")
    p.add_argument("--seeds", type=int, nargs="+", default=[1],
                   help="replicate seeds of the virtual specimen (several give an error band)")
    p.add_argument("--window", type=float, default=0.5, metavar="MM",
                   help="the virtual force at a recorded depth is that of a least-squares line through the simulated "
                        "force over depth +- window/2")
    p.add_argument("--depth-range", type=float, nargs=2, default=(1.0, 8.0), metavar=("FROM", "TO"),
                   help="recorded depths that count in the error (mm)")
    p.add_argument("--speed", type=float, default=None, metavar="MM_PER_S",
                   help="indenter penetration speed (default: quasi-static for the preset, see 'run --help')")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _spec_from_args(args):
    from taichi_cbr.lab.gradation import SpecimenSpec, load_gradation, named_specimen

    if args.gradation_file:
        gradation = load_gradation(args.gradation_file)
        return SpecimenSpec(name=gradation.name, gradation=gradation,
                            porosity=args.porosity if args.porosity is not None else CUSTOM_GRADATION_POROSITY)
    if not args.specimen:
        raise _CLIError("give --specimen or --gradation-file")
    from taichi_cbr.lab.specimen import default_porosity

    porosity = args.porosity if args.porosity is not None else default_porosity(args.specimen, args.preset)
    return named_specimen(args.specimen, porosity=porosity)


def _calibration_parameter(text: str) -> str:
    """``--parameter``: a parameter with a calibration scale (its calibration name; an alias says it)."""
    from taichi_cbr.studies.calibration import CalibrationError, _parameter

    try:
        return _parameter(text.strip()).name
    except CalibrationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _candidate_name(text: str) -> str:
    """``--candidate``: a name of the candidate table, or ``all``; the table is read when the option
    is given (it loads the contact laws, and so Taichi: not for every command's parser)."""
    from taichi_cbr.studies.candidates import candidate_names

    name = text.strip()
    names = candidate_names()
    if name not in names:
        raise argparse.ArgumentTypeError(f"unknown candidate {name!r}; choose from {', '.join(names)}")
    return name


def _add_calibrate_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate a micro-parameter (ball stiffness by default) against a lab penetration curve",
        description=(
            "Calibrate micro-parameters against a recorded force-depth curve as in the paper's section 4.2: a "
            "coarse sweep (ball stiffness 2e5, 2e6, 2e7, 2e8 N/m), a bracket where the virtual curve crosses the lab "
            "curve, then bisection (steps of 0.05e7 N/m for the 16 and 19 mm classes) until the virtual curve is "
            "within the tolerance. Error: relative force difference at every recorded depth in [1, 8] mm, the "
            "virtual force at a depth is that of a least-squares line through the simulated force over depth +- 0.25 mm; "
            "a fit has max error <= 5 %. Writes calibration.json "
            "and calibration.png into --out; simulations and formed specimens are kept in the run store (--store, "
            "default OUT/store) so an interrupted calibration resumes. Exit status: 0 fit, 1 no fit (the best found is reported), 2 bad input."
        ),
        formatter_class=_HelpFormatter,
    )
    _add_lab_args(p)
    _add_specimen_args(p, "single-9.5")
    p.add_argument("--out", default="runs/calibration", help="output folder")
    _add_store_arg(p)
    p.add_argument("--parameter", action="append", type=_calibration_parameter, default=None, metavar="NAME",
                   help="parameter to calibrate (default ball_stiffness): any that 'taichi-cbr parameters' lists with "
                        "a calibration scale (ball_stiffness, ball_friction, wall_stiffness, wall_friction, and the "
                        "contact laws' such as rolling_friction and shear_modulus); repeat to calibrate several "
                        "jointly (cyclic coordinate search)")
    p.add_argument("--values", type=float, nargs="+", help="coarse sweep values of the (first) parameter")
    p.add_argument("--range", type=float, nargs=2, metavar=("FROM", "TO"), help="search range of the (first) parameter")
    p.add_argument("--method", choices=("auto", "bisection", "steps"), default="auto",
                   help="refinement: auto = steps for the 16 and 19 mm classes, bisection otherwise")
    p.add_argument("--step", type=float, help="step of the steps method (default 0.05e7 N/m for the stiffness)")
    p.add_argument("--tolerance", type=float, default=5.0, metavar="PERCENT", help="max relative error of a fit")
    p.add_argument("--resolution", type=float, default=0.01, help="stop when the bracket is this narrow (relative)")
    p.add_argument("--max-trials", type=int, help="trial budget per parameter (default 12; 44 for steps)")
    p.add_argument("--objective", choices=("max", "mean"), default="max", help="error that ranks the trials")
    p.add_argument("--reform", action="store_true",
                   help="form a specimen for every trial stiffness instead of reusing one per seed")
    p.add_argument("--forming-stiffness", type=float, metavar="N_PER_M",
                   help="ball stiffness the reused specimens are formed at (default: --stiffness, else Table 3)")
    p.add_argument("--no-confirm", action="store_true",
                   help="skip the confirmation run on specimens formed at the calibrated stiffness")
    p.add_argument("--cycles", type=int, default=2, help="coordinate-search cycles for several parameters")
    p.add_argument("--stiffness", type=float, metavar="N_PER_M", help="ball stiffness while it is not calibrated")
    p.add_argument("--friction", type=float, default=None,
                   help=f"ball friction while it is not calibrated (default: the parameter's, "
                        f"{_g(MICRO_DEFAULT['ball_friction'])})")
    p.add_argument("--wall-stiffness", type=float, default=None, metavar="N_PER_M",
                   help=f"wall kn = ks (default: the parameter's, {_g(MICRO_DEFAULT['wall_stiffness_N_per_m'])})")
    p.add_argument("--wall-friction", type=float, default=None,
                   help=f"wall friction (default: the parameter's, {_g(MICRO_DEFAULT['wall_friction'])})")
    _add_physics_args(p)
    _add_executor_args(p)
    p.set_defaults(handler=_cmd_calibrate)


def _cmd_calibrate(args) -> int:
    from taichi_cbr.studies.calibration import NoFitInRange, calibrate
    from taichi_cbr.studies.executor import ExecutorError, get_executor
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig

    try:
        spec = _spec_from_args(args)
        base = MicroParameters(**_micro_flags(args))
        base = _physics(args, base)
        pen = PenetrationConfig(speed_m_s=_speed_m_s(args))
        executor = get_executor(args.scheduler, args.workers)
        _check_out_dir(args.out)
    except (ValueError, ExecutorError) as exc:
        raise _CLIError(str(exc)) from None
    try:
        result = calibrate(args.recording, spec, preset=_settings_protocol(args), parameters=args.parameter or ["ball_stiffness"],
                           base_params=base, seeds=args.seeds, values=args.values, value_range=args.range,
                           method=args.method, step=args.step, tolerance_percent=args.tolerance,
                           resolution=args.resolution, max_trials=args.max_trials, window_mm=args.window,
                           depth_range_mm=tuple(args.depth_range), objective=args.objective,
                           reuse_specimens=not args.reform, forming_stiffness=args.forming_stiffness,
                           confirm=not args.no_confirm, cycles=args.cycles, penetration=pen, executor=executor,
                           out_dir=args.out, store_dir=args.store, progress=not args.quiet)
    except NoFitInRange as exc:
        print(f"{PROG}: no fit: {exc}\n  outputs in {args.out}/", file=sys.stderr)
        _write_report(args.out)
        return 1
    except ValueError as exc:  # StudyError (CalibrationError, LabCurveError), RecordingError
        raise _CLIError(str(exc)) from None
    finally:
        executor.close()
    lines = [f"{result.status}: {result.message}", f"  stopped: {result.stopping_reason}"]
    lines += [f"  note: {n}" for n in result.data["notes"]]
    c = result.counts
    lines.append(f"  {c['simulations_run']} simulations run, {c['simulations_from_disk']} read from disk, "
                 f"{c['specimens_formed']} specimens formed; {result.wall_s:.1f} s")
    lines.append(f"  outputs in {args.out}/ (calibration.json, calibration.png)")
    print("\n".join(lines))
    _write_report(args.out)
    return 0 if result.status == "fit" else 1


def _add_validate_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="run a specimen with calibrated parameters and compare it with a lab curve",
        description=(
            "Run a gradation with calibrated per-class parameters (calibration.json files of 'calibrate', or a JSON "
            "of MicroParameters fields) and report the error against a recording, measured as in 'calibrate', "
            "against a tolerance (default: the paper's, gradation one 5 %, two 15 %, three 10 %; else 5 %). "
            "Writes validation.json and validation.png. Exit status: 0 within, 1 outside the tolerance, 2 bad input."
        ),
        formatter_class=_HelpFormatter,
    )
    _add_lab_args(p)
    _add_specimen_args(p, "gradation-one")
    p.add_argument("--params", nargs="+", required=True, metavar="JSON",
                   help="calibration.json files (one per size class) or a parameters JSON")
    p.add_argument("--tolerance", type=float, metavar="PERCENT", help="max relative error (default: the paper's)")
    p.add_argument("--out", default="runs/validation", help="output folder")
    _add_store_arg(p)
    _add_physics_args(p)
    _add_executor_args(p)
    p.set_defaults(handler=_cmd_validate)


def _cmd_validate(args) -> int:
    from taichi_cbr.studies.calibration import load_calibrated_params, validate
    from taichi_cbr.studies.executor import ExecutorError, get_executor
    from taichi_cbr.lab.penetration import PenetrationConfig

    try:
        spec = _spec_from_args(args)
        params = _physics(args, load_calibrated_params(args.params))
        pen = PenetrationConfig(speed_m_s=_speed_m_s(args))
        executor = get_executor(args.scheduler, args.workers)
        _check_out_dir(args.out)
    except (ValueError, ExecutorError) as exc:
        raise _CLIError(str(exc)) from None
    try:
        data = validate(args.recording, spec, params, preset=_settings_protocol(args), seeds=args.seeds,
                        tolerance_percent=args.tolerance, window_mm=args.window,
                        depth_range_mm=tuple(args.depth_range), penetration=pen, executor=executor, out_dir=args.out,
                        store_dir=args.store, progress=not args.quiet)
    except ValueError as exc:
        raise _CLIError(str(exc)) from None
    finally:
        executor.close()
    print(data["message"])
    print(f"  outputs in {args.out}/ (validation.json, validation.png)")
    _write_report(args.out)
    return 0 if data["within_tolerance"] else 1


def _add_diagnose_parser(subparsers) -> None:
    from taichi_cbr.studies.diagnosis import DEFAULT_NULL_SEEDS, HELD_OUT_RULES, DiagnosisConfig

    p = subparsers.add_parser(
        "diagnose",
        help="locate where a simulation and a recording differ and name the physics left out",
        description=(
            "Diagnose the mismatch between the virtual test and a recording. (1) The baseline (MicroParameters() and "
            "the preset's forming protocol, or --params / --set) is run on every --seeds; the seeds' curves give the "
            "simulation's envelope and scatter, the recording's noise comes from its replicates or its high-frequency "
            "residual (at least 2 %%). (2) The residual is located in depth and described by signature features "
            "(zero offset, initial curvature and slope, level, F(5)/F(2.5), late curvature, load drops), each against "
            "the seeds' band. (3) Candidates (by default %s; --candidate all adds the registry's others) are fitted, best-matching signature "
            "first, by simulation on the baseline's formed specimens (forming candidates re-form them) or by curve "
            "transforms (seating, frame compliance: no simulation). (4) Every hypothesis (the baseline, each "
            "candidate, two effects together where no single one fits, a smooth discrepancy: 'none of my candidates') "
            "gets a posterior probability: its family integrated over the prior on its range under a Student-t "
            "scatter of one specimen (from the seeds and the --null-seeds, scaled by the null or held-out seeds), "
            "the lab's facts narrowing the priors; the verdict is the smallest set holding 90 %%, the baseline ruled "
            "out for a recording outside the 95 %% band of one fresh specimen at half the depths or more. (5) Each "
            "simulated member of the set is run at its fitted value (--no-confirm skips it) and the set read again. "
            "The earlier threshold criterion (BIC against the held-out seeds) is reported beside it. Writes "
            "diagnosis.json, diagnosis.png and report.html into --out; every simulation is kept in the run store "
            "(--store, default OUT/store), so a rerun resumes. Exit status: 0 explained or within the scatter, 1 unexplained, "
            "2 bad input." % "the default set of the candidate table, docs/diagnosis.md section 3"),
        formatter_class=_HelpFormatter,
    )
    _add_lab_args(p)
    # the misfit is in force: 0.5 mm counts; seeds and preset: 1 2 3 and fast, or the library's (_library_defaults)
    p.set_defaults(seeds=None, depth_range=(0.5, 8.0))
    _add_specimen_args(p, None)
    p.set_defaults(preset=None)
    p.add_argument("--params", nargs="+", metavar="JSON",
                   help="baseline parameters: calibration.json files of 'calibrate' or a JSON of MicroParameters fields "
                        "(default MicroParameters())")
    p.add_argument("--candidate", action="append", type=_candidate_name, default=None, metavar="NAME",
                   help="candidate to try (repeatable; all: every candidate; default the default set, "
                        "docs/diagnosis.md section 3)")
    p.add_argument("--max-simulated", type=int, metavar="N",
                   help="simulate only the N simulated candidates whose signature matches best (default all)")
    p.add_argument("--null-seeds", type=int, nargs="*", default=None, metavar="SEED",
                   help="seeds of effect-free baseline specimens: with the --seeds they are the sample of the "
                        "scatter of one specimen and of its band, and each, diagnosed like the recording against the "
                        "envelope of all --seeds, sets the scatter's scale in place of the held-out seeds (one "
                        "forming and one penetration each; default the %d seeds after the largest of --seeds, or "
                        "the library's; --null-seeds alone: none, the held-out seeds instead)" % DEFAULT_NULL_SEEDS)
    p.add_argument("--baseline-prior", type=float, default=DiagnosisConfig.baseline_prior, metavar="P",
                   help="prior probability of the baseline (\"nothing to add\") among the hypothesis classes, in "
                        "(0, 1); the other classes share the rest equally (default %(default)g)")
    p.add_argument("--held-out-rule", default="max", choices=HELD_OUT_RULES,
                   help="how the held-out (or null) seeds set a candidate's thresholds: max = the largest dBIC and "
                        "RMSE cut they reach, median_cut = the largest dBIC and the median cut, median = the medians, "
                        "scaled = each dBIC scaled to an effect-free misfit first (docs/diagnosis.md)")
    p.add_argument("--noise", type=float, default=2.0, metavar="PERCENT",
                   help="least relative noise of a recording (used when its high-frequency residual is smaller and "
                        "no replicates are given)")
    p.add_argument("--recorded-porosity", type=float, metavar="N",
                   help="porosity measured on the recorded specimen (1 - dry density / grain density): the baseline "
                        "is formed to it and density is no candidate (the default baseline's specimens are formed first, or "
                        "read from disk, to see where forming lands)")
    confirm = p.add_mutually_exclusive_group()
    confirm.add_argument("--no-confirm", dest="confirm", action="store_false", default=None,
                         help="do not simulate the verdict's explanations at their fitted values (the set then rests "
                              "on the grid's interpolation, and diagnosis.json says so; the default with --library)")
    confirm.add_argument("--confirm", dest="confirm", action="store_true", default=None,
                         help="simulate the verdict's explanations at their fitted values (the default, except with "
                              "--library)")
    p.add_argument("--no-probe", dest="probe", action="store_false",
                   help="do not append a hold, an unload and a reload to the confirmation runs (no measurement is "
                        "proposed to separate the explanations; a recording with segments is still compared on them)")
    p.add_argument("--library", metavar="DIR_OR_FILE",
                   help="read every run before the fit from a library of runs ('taichi-cbr library build': a folder, "
                        "or its curves-only .json.gz file) and simulate nothing; the specimen, porosity, preset, "
                        "seeds, candidates, speed and contact model default to the library's, and a library built "
                        "with other settings is refused")
    p.add_argument("--no-library", dest="use_shipped", action="store_false",
                   help="simulate the runs even where a library shipped with the package holds them (by default a "
                        "diagnosis with the settings of a shipped library, gradation one with the fast preset and "
                        "seeds 1 2 3, reads its runs and answers in seconds)")
    p.add_argument("--out", default="runs/diagnosis", help="output folder")
    _add_store_arg(p)
    p.add_argument("--threads", type=int, default=1, metavar="N", help="CPU threads per simulation")
    _add_physics_args(p)
    _add_executor_args(p)
    p.set_defaults(handler=_cmd_diagnose)


def _diagnosis_baseline(args):
    """The baseline of a diagnosis or a library: ``(spec, protocol, params, penetration)`` from
    --specimen / --gradation-file, --preset, --porosity, --params, --contact-model, --set and --speed."""
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.studies.calibration import load_calibrated_params

    spec = _spec_from_args(args)
    params = load_calibrated_params(args.params) if args.params else None
    params = _physics(args, params or MicroParameters())
    return spec, _settings_protocol(args), params, PenetrationConfig(speed_m_s=_speed_m_s(args))


def _library_defaults(args) -> None:
    """With --library: the specimen, its porosity, the preset, the seeds, the candidates, the speed
    and the contact model not given are the library's, and confirmations are off unless --confirm
    (without it: preset fast, seeds 1 2 3, confirmations on)."""
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS
    from taichi_cbr.studies.diagnosis import default_null_seeds
    from taichi_cbr.studies.library import open_library

    if args.library is None:
        args.preset = args.preset or "fast"
        args.seeds = args.seeds or [1, 2, 3]
        if args.null_seeds is None:
            args.null_seeds = list(default_null_seeds(args.seeds))
        return
    lib = open_library(args.library)
    m = lib.manifest
    if args.null_seeds is None:
        args.null_seeds = list(m["settings"].get("null_seeds") or [])
    if args.specimen is None and args.gradation_file is None and m.get("specimen_name") in NAMED_SPECIMENS:
        args.specimen = m["specimen_name"]
    args.preset = args.preset or m.get("preset_name") or "fast"
    args.seeds = args.seeds or list(m["settings"]["seeds"])
    if args.porosity is None and args.specimen == m.get("specimen_name"):
        args.porosity = m["settings"]["specimen"]["porosity"]
    if args.candidate is None:
        args.candidate = list(m.get("candidate_names") or m["candidates"])
    if args.speed is None and m["settings"]["penetration"].get("speed_m_s") is not None:
        args.speed = m["settings"]["penetration"]["speed_m_s"] * 1e3
    sets_model = any(t.partition("=")[0].strip() == "contact_model" for t in args.settings)
    if args.contact_model is None and not args.params and not sets_model:
        args.contact_model = m["settings"]["params"].get("contact_model")
    if args.confirm is None:
        args.confirm = False
    args.library_manifest = lib


def _shipped_library(args, spec, protocol, params, pen) -> None:
    """Without --library: a library shipped with the package that holds every run of this diagnosis
    (the same settings, seeds and candidates; no recorded porosity, which forms a new baseline) is
    read instead of simulating, confirmations off unless --confirm; --no-library simulates."""
    from taichi_cbr.lab.lab_facts import combined_porosity, read_lab_facts
    from taichi_cbr.studies.candidates import BaseSetup, get_candidates
    from taichi_cbr.studies.lab_knowledge import penetration_from_facts
    from taichi_cbr.studies.library import library_settings, shipped_library_for

    if args.library is not None or not args.use_shipped or args.recorded_porosity is not None:
        return
    try:
        facts = [read_lab_facts(r) for r in args.recording]
        if combined_porosity(facts) is not None:
            return
        pen, _ = penetration_from_facts(pen, facts)  # the lab's piston and surcharge: the library's must match
    except (OSError, ValueError):
        return  # the diagnosis reads the recording again and says what is wrong with it
    settings = library_settings(BaseSetup(spec, protocol, params, pen), args.seeds, args.null_seeds)
    lib = shipped_library_for(settings, get_candidates(tuple(args.candidate) if args.candidate else None))
    if lib is None:
        return
    args.library = str(lib.path)
    args.library_manifest = lib
    if args.confirm is None:
        args.confirm = False
    if not args.quiet:
        print(f"diagnose: the library shipped with the package ({lib.path.name}) holds every run of this diagnosis: "
              f"nothing is simulated (--no-library simulates them)", file=sys.stderr, flush=True)


def _cmd_diagnose(args) -> int:
    import time

    from taichi_cbr.studies.diagnosis import DiagnosisConfig, diagnose, summary_lines
    from taichi_cbr.studies.executor import ExecutorError, SerialExecutor, get_executor

    t0 = time.perf_counter()
    try:
        _library_defaults(args)
        spec, protocol, params, pen = _diagnosis_baseline(args)
        _shipped_library(args, spec, protocol, params, pen)
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        confirm = True if args.confirm is None else args.confirm
        config = DiagnosisConfig(seeds=tuple(args.seeds), candidates=tuple(args.candidate) if args.candidate else None,
                                 depth_range_mm=tuple(args.depth_range), window_mm=args.window,
                                 noise_fraction=args.noise / 100.0, max_simulated_candidates=args.max_simulated,
                                 null_seeds=tuple(args.null_seeds), held_out_rule=args.held_out_rule,
                                 recorded_porosity=args.recorded_porosity, confirm=confirm,
                                 probe=args.probe, baseline_prior=args.baseline_prior)
        if args.library is not None and not confirm:
            executor = SerialExecutor()  # nothing is simulated: no pool to start
        else:
            executor = get_executor(args.scheduler, args.workers, threads_per_task=args.threads)
        _check_out_dir(args.out)
    except (ValueError, ExecutorError) as exc:
        raise _CLIError(str(exc)) from None
    try:
        result = diagnose(args.recording, spec, preset=protocol, params=params, config=config, penetration=pen,
                          executor=executor, out_dir=args.out, store_dir=args.store, progress=not args.quiet,
                          library=getattr(args, "library_manifest", None))
    except ValueError as exc:  # StudyError (DiagnosisError, LabCurveError, LibraryError), RecordingError
        raise _CLIError(str(exc)) from None
    finally:
        executor.close()
    print("\n".join(summary_lines(result)))
    lib = result.data.get("library")
    if lib is not None:
        print(f"  from the library {lib['path']} ({lib['form']}): {lib['runs_read']} runs read, "
              f"{lib['simulations_run']} simulated; "
              + ("explanations confirmed at their fitted values (--confirm)" if lib["confirm"] else
                 "no confirmation at the fitted values (--confirm asks for them)"))
    print(f"  outputs in {args.out}/ (diagnosis.json, diagnosis.png); {time.perf_counter() - t0:.1f} s wall time")
    _write_report(args.out)
    return 1 if result.verdict == "unexplained" else 0


# ---------------------------------------------------------------------------
# library (taichi_cbr.studies.library)
# ---------------------------------------------------------------------------


def _add_library_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "library", help="build, pack and list libraries of runs per specimen for 'diagnose --library'",
        description=(
            "A library holds every run a diagnosis of one specimen submits before its fit (the baseline on its seeds "
            "and every candidate's grid on the same seeds), which depend on the specimen, preset, baseline "
            "parameters, penetration settings and seeds, never on the recording. 'diagnose --library' reads them "
            "and simulates nothing. 'build' runs them (resumable: the library folder is a run store), 'pack' writes "
            "the curves-only form (one .json.gz file, no specimens), 'list' and 'info' say what libraries hold."))
    sub = p.add_subparsers(dest="library_command", metavar="ACTION")
    b = sub.add_parser("build", help="run a diagnosis' runs once into a library folder", formatter_class=_HelpFormatter,
                       description="Run the baseline on every --seeds and every candidate's grid on the same seeds, "
                                   "exactly the runs 'diagnose' would submit with the same settings, into the library "
                                   "folder --out (a run store: a build stopped part way resumes), with a cost estimate "
                                   "first, and write its manifest library.json.")
    _add_specimen_args(b, None)
    b.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="replicate seeds of the virtual specimen")
    b.add_argument("--null-seeds", type=int, nargs="*", default=None, metavar="SEED",
                   help="seeds of effect-free baseline specimens (diagnose --null-seeds; the same default: the "
                        "seeds after the largest of --seeds; --null-seeds alone: none)")
    b.add_argument("--params", nargs="+", metavar="JSON",
                   help="baseline parameters: calibration.json files or a JSON of MicroParameters fields")
    b.add_argument("--candidate", action="append", type=_candidate_name, default=None, metavar="NAME",
                   help="candidate whose grid to run (repeatable; default all)")
    b.add_argument("--speed", type=float, default=None, metavar="MM_PER_S",
                   help="indenter penetration speed (default: quasi-static for the preset)")
    b.add_argument("--out", required=True, metavar="DIR", help="the library folder")
    b.add_argument("--curves-only", action="store_true",
                   help="also write the curves-only form, DIR.json.gz (see 'library pack')")
    b.add_argument("--threads", type=int, default=1, metavar="N", help="CPU threads per simulation")
    b.add_argument("--quiet", action="store_true", help="no progress lines")
    _add_physics_args(b)
    _add_executor_args(b)
    b.set_defaults(handler=_cmd_library_build)
    k = sub.add_parser("pack", help="write a library folder's curves-only form (one .json.gz file)",
                       description="Write every run's force-depth curve and the manifest of the library folder DIR "
                                   "into one gzip-compressed JSON file, without specimens; 'diagnose --library FILE' "
                                   "reads it as it reads the folder (confirmations then form their specimens again).")
    k.add_argument("folder", metavar="DIR", help="a library folder")
    k.add_argument("--out", required=True, metavar="FILE", help="the file to write (.json.gz)")
    k.set_defaults(handler=_cmd_library_pack)
    ls = sub.add_parser("list", help="one line per library: specimen, preset, seeds, candidates, runs, size")
    ls.add_argument("libraries", nargs="+", metavar="DIR_OR_FILE")
    ls.set_defaults(handler=_cmd_library_list)
    i = sub.add_parser("info", help="what a library holds: settings, candidates and grids, runs, versions, machine")
    i.add_argument("library", metavar="DIR_OR_FILE")
    i.set_defaults(handler=_cmd_library_info)
    p.set_defaults(handler=lambda args: (p.print_help(sys.stderr), 2)[1])


def _cmd_library_build(args) -> int:
    from taichi_cbr.studies.candidates import BaseSetup, get_candidates
    from taichi_cbr.studies.diagnosis import default_null_seeds
    from taichi_cbr.studies.executor import ExecutorError, get_executor
    from taichi_cbr.studies.library import build_library, pack_library

    try:
        spec, protocol, params, pen = _diagnosis_baseline(args)
        if len(args.seeds) < 2 or len(set(args.seeds)) != len(args.seeds):
            raise ValueError(f"--seeds: a diagnosis needs at least 2 distinct seeds, got {args.seeds}")
        if args.null_seeds is None:
            args.null_seeds = list(default_null_seeds(args.seeds))
        if set(args.null_seeds) & set(args.seeds):
            raise ValueError(f"--null-seeds must not be among the seeds {args.seeds}")
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        candidates = get_candidates(args.candidate)
        _check_out_dir(args.out)
        executor = get_executor(args.scheduler, args.workers, threads_per_task=args.threads)
    except (ValueError, ExecutorError) as exc:
        raise _CLIError(str(exc)) from None
    say = (lambda _m: None) if args.quiet else None
    try:
        lib = build_library(BaseSetup(spec, protocol, params, pen), args.seeds, candidates, args.out, executor,
                            null_seeds=args.null_seeds, say=say)
    except ValueError as exc:
        raise _CLIError(str(exc)) from None
    finally:
        executor.close()
    print("\n".join(lib.describe()))
    if args.curves_only:
        from pathlib import Path

        path = pack_library(args.out, Path(str(Path(args.out)).rstrip("/") + ".json.gz"))
        print(f"  curves only: {path} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0 if not any(r.get("failure") for r in lib.manifest["runs"]) else 1


def _cmd_library_pack(args) -> int:
    from taichi_cbr.studies.library import pack_library

    try:
        path = pack_library(args.folder, args.out)
    except ValueError as exc:
        raise _CLIError(str(exc)) from None
    print(f"{path} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0


def _cmd_library_list(args) -> int:
    from taichi_cbr.studies.library import open_library

    for path in args.libraries:
        try:
            lib = open_library(path)
        except ValueError as exc:
            raise _CLIError(str(exc)) from None
        m, s = lib.manifest, lib.manifest["settings"]
        print(f"{path}: {s['specimen']['name']} · preset {s['preset']['name']} · seeds {' '.join(map(str, s['seeds']))}"
              f" · candidates {', '.join(m.get('candidate_names') or m['candidates']) or 'none'} · {len(m['runs'])} runs · "
              f"{lib.size_bytes() / 1e6:.2f} MB · {lib.form} · taichi_cbr {m['package_version']}")
    return 0


def _cmd_library_info(args) -> int:
    from taichi_cbr.studies.library import open_library

    try:
        lib = open_library(args.library)
    except ValueError as exc:
        raise _CLIError(str(exc)) from None
    print("\n".join(lib.describe()))
    return 0


def _add_sweep_parser(subparsers) -> None:
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS

    p = subparsers.add_parser(
        "sweep",
        help="run a grid of virtual tests (e.g. the paper's stiffness sweep) into one CSV table",
        description=(
            "Run every combination of the given values as independent virtual CBR tests on a local process pool or "
            "a Dask cluster (--scheduler), and write sweep.csv (one row per test: parameters, CBR, forces at 2.5 / "
            "5 / 8 mm, errors against --recording if given). Each finished test is a file in OUT/tasks/: a sweep "
            "run again into the same folder skips the finished ones; the simulations are kept in the run store "
            "(--store, default OUT/store), shared with every command pointed at it. Default: the paper's sweep, ball stiffness "
            "2e5, 2e6, 2e7, 2e8 N/m for the five single sizes."
        ),
        formatter_class=_HelpFormatter,
    )
    p.add_argument("--specimen", nargs="+", choices=NAMED_SPECIMENS, metavar="SPECIMEN",
                   default=["single-4.75", "single-9.5", "single-13.2", "single-16", "single-19"],
                   help="built-in specimens (names as in 'run')")
    p.add_argument("--stiffness", type=float, nargs="+", default=list(MICRO["ball_stiffness_N_per_m"].coarse),
                   metavar="N_PER_M", help="ball kn = ks values")
    p.add_argument("--friction", type=float, nargs="+", default=[MICRO_DEFAULT["ball_friction"]], help="ball friction values")
    p.add_argument("--wall-stiffness", type=float, nargs="+", default=[MICRO_DEFAULT["wall_stiffness_N_per_m"]],
                   metavar="N_PER_M", help="wall kn = ks values")
    p.add_argument("--wall-friction", type=float, nargs="+", default=[MICRO_DEFAULT["wall_friction"]],
                   help="wall friction values")
    p.add_argument("--seeds", type=int, nargs="+", default=[1], help="seeds of the virtual specimens")
    p.add_argument("--porosity", type=float, nargs="+", help="target porosities (default: each specimen's own)")
    p.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"), help="forming protocol")
    p.add_argument("--speed", type=float, default=None, metavar="MM_PER_S",
                   help="indenter penetration speed (default: quasi-static for the preset, see 'run --help')")
    p.add_argument("--recording", action="append", metavar="CSV", help="rank the tests by their error against it")
    p.add_argument("--contact-model", nargs="+", choices=catalogue.contact_models(), default=None,
                   help=f"contact models to sweep (default {DEFAULT_CONTACT_MODEL}; the paper's is linear)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=V1[,V2...]", dest="settings",
                   help="sweep any registered parameter over the given values, e.g. --set rolling_friction=0.1,0.2 "
                        "(repeatable; 'taichi-cbr parameters' lists them)")
    p.add_argument("--out", default="runs/sweep", help="output folder")
    _add_store_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    _add_executor_args(p)
    p.set_defaults(handler=_cmd_sweep)


def _cmd_sweep(args) -> int:
    from taichi_cbr.studies.executor import ExecutorError, get_executor
    from taichi_cbr.studies.sweep import build_grid, run_sweep

    from taichi_cbr.lab import registry

    axes = {"specimen": args.specimen, "porosity": args.porosity or [None], "seed": args.seeds,
            "ball_stiffness": args.stiffness, "ball_friction": args.friction, "wall_stiffness": args.wall_stiffness,
            "wall_friction": args.wall_friction, "contact_model": args.contact_model or [DEFAULT_CONTACT_MODEL]}
    try:
        for pair in args.settings:
            name, sep, values = pair.partition("=")
            if not sep or not values:
                raise ValueError(f"--set takes NAME=V1[,V2...], got {pair!r}")
            axes[name.strip()] = [registry.parse_value(name.strip(), v) for v in values.split(",")]
        tasks = build_grid(axes, {"preset": args.preset, "speed_mm_s": args.speed})
        executor = get_executor(args.scheduler, args.workers)
        _check_out_dir(args.out)
    except (ValueError, ExecutorError) as exc:
        raise _CLIError(str(exc)) from None
    try:
        result = run_sweep(tasks, args.out, executor, recording=args.recording, progress=not args.quiet,
                           store_dir=args.store)
    except ValueError as exc:
        raise _CLIError(str(exc)) from None
    finally:
        executor.close()
    print(f"sweep: {len(tasks)} tasks ({result.executed} run, {result.from_disk} from disk, {result.failed} failed) "
          f"in {result.wall_s:.1f} s; table {result.table_path}")
    _write_report(args.out)
    return 0 if result.failed == 0 else 1


# ---------------------------------------------------------------------------
# report (taichi_cbr.studies.report)
# ---------------------------------------------------------------------------


def _add_report_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="(re)build report.html, one self-contained page, from the files of an output folder",
        description=(
            "Build DIR/report.html from the files that 'run', 'calibrate', 'validate' or 'sweep' wrote into DIR "
            "(result.json, calibration.json, validation.json, sweep.csv and the files beside them), for a finished "
            "or a resumed folder. The page embeds its images and animations, needs no network and no script, "
            "and prints. Those commands write it themselves at the end."
        ),
    )
    p.add_argument("folder", metavar="DIR", help="output folder of a taichi-cbr command")
    p.set_defaults(handler=_cmd_report)


def _write_report(folder):
    """Write folder/report.html and print its path; a folder it cannot be built from is a CLI error."""
    from taichi_cbr.studies.report import ReportError, write_report

    try:
        path = write_report(folder)
    except ReportError as exc:
        raise _CLIError(str(exc)) from None
    print(f"  report: {path}")
    return path


def _cmd_report(args) -> int:
    _write_report(args.folder)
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
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_run_parser(subparsers)
    _add_cbr_parser(subparsers)
    _add_render_parser(subparsers)
    _add_export_parser(subparsers)
    _add_calibrate_parser(subparsers)
    _add_validate_parser(subparsers)
    _add_diagnose_parser(subparsers)
    _add_sweep_parser(subparsers)
    _add_library_parser(subparsers)
    p = subparsers.add_parser("parameters", help="list every parameter --set accepts (unit, range, stage, default)",
                              description="List the parameter registry: every micro-parameter and switch of a run, "
                                          "with its default, allowed values, the stage it acts in and its meaning.")
    p.set_defaults(handler=_cmd_parameters)
    _add_report_parser(subparsers)
    return parser


def _cmd_parameters(args) -> int:
    from taichi_cbr.lab import registry

    print(registry.listing())
    return 0


# a negative number argparse would take for an option ('-1e7'; argparse itself knows '-1' and '-1.5')
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--stiffness -1e7`` as ``--stiffness=-1e7``: the option's range check then answers with its
    allowed range, instead of argparse's "expected one argument"."""
    out, i = [], 0
    while i < len(argv):
        arg = argv[i]
        if arg.startswith("--") and "=" not in arg and i + 1 < len(argv) and _NEGATIVE_NUMBER.match(argv[i + 1]):
            out.append(f"{arg}={argv[i + 1]}")
            i += 2
        else:
            out.append(arg)
            i += 1
    return out


def main(argv=None) -> int:
    """Run ``taichi-cbr`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    Errors in the input print ``taichi-cbr: error: <message>`` to stderr and return 2.
    """
    import warnings

    from taichi_cbr.core import interrupts

    interrupts.install()
    try:
        parser = build_parser()
        args = parser.parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted (Ctrl-C) while starting: nothing was computed.", file=sys.stderr)
        return 130
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2

    def show(message, category, filename, lineno, file=None, line=None):  # one line, no source
        print(f"{PROG}: warning: {message}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = show
            warnings.simplefilter("ignore", DeprecationWarning)  # libraries' notes to developers, not to a lab
            rc = handler(args)
        _say_aliases(rc)
        return rc
    except _CLIError as exc:
        _say_aliases(2)
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        interrupts.delivered()
        if isinstance(exc, interrupts.Terminated):
            print(f"{PROG}: stopped (SIGTERM). {_what_is_kept(args)}", file=sys.stderr)
            return 143
        print(f"{PROG}: interrupted (Ctrl-C). {_what_is_kept(args)}", file=sys.stderr)
        return 130


def _say_aliases(rc: int) -> None:
    """After a command that did its work (exit status 0 or 1), say on stderr the parameter each
    alias the user gave stands for (``--stiffness is the parameter ball_stiffness_N_per_m``); a
    refused command's one error line names the parameter itself."""
    registry = sys.modules.get("taichi_cbr.lab.registry")  # only where a command read parameters
    if registry is not None:
        registry.say_aliases(quiet=rc not in (0, 1))


def _what_is_kept(args) -> str:
    """What an interrupted command leaves behind and how to go on, in one sentence."""
    from pathlib import Path

    out = getattr(args, "out", None)
    if args.command != "run" or out is None or not Path(out).is_dir():
        return "Nothing was finished; run the command again."
    folder = Path(out)
    layers = sorted(folder.glob("forming_layer*.npz"))
    done = "the run finished" if (folder / "result.json").exists() else None
    if (folder / "specimen.npz").exists():
        kept = f"the formed specimen is kept ({folder / 'specimen.npz'})"
    elif layers:
        kept = f"the finished layers are kept ({', '.join(p.name for p in layers)} in {folder})"
    else:
        kept = "no layer was finished"
    return (f"{kept[0].upper()}{kept[1:]}{'; ' + done if done else ''}; run the same command again to resume "
            "(every file in the folder is complete; result.json is written only when a run finishes).")


if __name__ == "__main__":
    raise SystemExit(main())
