"""``python -m taichi_cbr`` and the ``taichi-cbr`` command: the command-line tool
(:func:`taichi_cbr.cli.main`); a Ctrl-C while the tool is still importing is answered with one
sentence and exit status 130, as one during a run is."""

import sys


def entry() -> int:
    try:
        from taichi_cbr.cli import main
    except KeyboardInterrupt:
        print("taichi-cbr: interrupted (Ctrl-C) while starting: nothing was computed.", file=sys.stderr)
        return 130
    return main()


if __name__ == "__main__":
    raise SystemExit(entry())
