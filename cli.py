"""The user's entry point: ``python cli.py collect ...`` (installed, the same is ``l2m collect ...``).

The commands live in :mod:`l2m.cli`.
"""

from l2m.cli import main

if __name__ == "__main__":
    main()
