"""``python -m gtd``: see :mod:`gtd.cli`."""

from gtd.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
