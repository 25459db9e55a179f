"""``python -m jaxlagrange``: the same command line as the ``jaxlagrange`` script."""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
