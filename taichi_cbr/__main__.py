"""``python -m taichi_cbr``: the ``taichi-cbr`` command-line tool."""

from taichi_cbr.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
