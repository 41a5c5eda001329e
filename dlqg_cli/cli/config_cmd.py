"""``dlqg config``: validate a config and print it resolved."""

from __future__ import annotations

import typer

from . import app
from ._common import ConfigArg, SetOpt, command, warn


@command(app, "config")
def config_command(config: ConfigArg, set_: SetOpt = None) -> None:
    """Validate CONFIG and print the resolved config (defaults filled in) as TOML.

    Every stage reads the same file; this shows exactly what they will see.
    A section that some stage needs and the file lacks ([trajectory], [noise],
    [cost]) is named on stderr, with the stages that will refuse the file.

    \b
    Example:
      dlqg config configs/ibm7535_angles.toml --set noise.Theta=[4e-4,4e-4]
    """
    from ..config import load_config

    cfg = load_config(config, set_ or ())
    typer.echo(cfg.to_toml(), nl=False)
    warn(cfg.missing_sections())
