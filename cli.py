"""Command line for the affordance-map pipeline: collect | label | train | evaluate (and view, inspect, demo).

Each command parses its options and calls one library function in ``l2m.pipeline``.
"""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Learning to Move with Affordance Maps (Qi et al., ICLR 2020), as an MCAP data pipeline.",
)


def fail(message: str) -> None:
    """Print a one-line error and exit non-zero."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


if __name__ == "__main__":
    app()
