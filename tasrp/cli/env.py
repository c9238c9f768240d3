"""`tasrp env ...`: look at the environment."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

env_app = typer.Typer(help="Inspect the pursuit environment.", no_args_is_help=True)


@env_app.command("show")
def show_command(
    scenario: Annotated[str, typer.Option(help="mixed, random, blocking or gate.")] = "gate",
    seed: Annotated[int, typer.Option(help="Key of the episode to draw.")] = 0,
    steps: Annotated[int, typer.Option(min=1, max=1000, help="Actions in the 3-D rollout.")] = 250,
    out: Annotated[
        Path, typer.Option(help="Folder for the PNG and PDF files (runs/ is git-ignored).")
    ] = Path("runs/env"),
) -> None:
    """Draw one layout from above and a short 3-D rollout (UAVs, target, cylinders, arena).

    Example:

        tasrp env show --scenario gate --seed 3 --out runs/env
    """
    from tasrp.env.params import SCENARIOS

    if scenario not in SCENARIOS:
        typer.echo(f"--scenario: {scenario!r} is not one of {list(SCENARIOS)}", err=True)
        raise typer.Exit(2)
    from tasrp.cli.render import show

    written = show(scenario, seed, out, steps)
    for name, path in written.items():
        typer.echo(f"{name}: {path}")
