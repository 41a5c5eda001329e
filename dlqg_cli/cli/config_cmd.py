"""``dlqg config``: validate a config and print it resolved."""

from __future__ import annotations

import typer

from . import app
from ._common import ConfigArg, SetOpt, command


@command(app, "config")
def config_command(config: ConfigArg, set_: SetOpt = None) -> None:
    """Validate CONFIG and print the resolved config (defaults filled in) as TOML.

    Every stage reads the same file; this shows exactly what they will see.

    \b
    Example:
      dlqg config configs/ibm7535_angles.toml --set noise.Theta=[4e-4,4e-4]
    """
    from ..config import load_config

    typer.echo(load_config(config, set_ or ()).to_toml(), nl=False)
