"""Generate a synthgaze dataset: ``python generate.py --n 5000`` (see ``--help``)."""

from synthgaze.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
