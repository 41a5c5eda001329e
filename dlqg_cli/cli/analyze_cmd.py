"""``dlqg analyze``: is the sampled linearization controllable and reconstructible?"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import ConfigArg, JsonOpt, SetOpt, command, warn
from .console import stdout_table


@command(app, "analyze")
def analyze_command(
    config: ConfigArg,
    linear: Annotated[Path, typer.Argument(metavar="LINEAR", help="Linearization artifact from `dlqg linearize`.",
                                           show_default=False)],
    strict: Annotated[bool, typer.Option("--strict", help="Exit 1 when a window is lost.")] = False,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Controllability and reconstructibility of the sampled linearization, before any design.

    For every window of analysis.window samples (default 2n): the smallest
    scaled singular value of the reachability Gramian (states reached by
    piecewise-constant inputs of unit energy through cost.R0) and of the
    reconstructibility Gramian (states seen by the samples through
    noise.Theta), sampled against continuous time over the same window; scaled
    so that units do not matter. A window is lost below analysis.rtol. Prints
    the table on stdout (--json: one JSON object) and one warning line on
    stderr per lost stretch; `dlqg design` stores the same figures in its
    artifact's analysis/ group.

    \b
    Examples:
      dlqg analyze configs/ibm7535_angles.toml linear.h5
      dlqg analyze configs/ibm7535_angles.toml linear.h5 --set 'output.measured=["dtheta1","dtheta2"]' --strict
    """
    import json

    from ..config import load_config
    from ..pipeline import analyze_file

    cfg = load_config(config, set_ or ())
    an = analyze_file(cfg, linear)
    if json_:
        typer.echo(json.dumps(summary(an)))
    else:
        rows = []
        for row in summary(an)["properties"]:
            rows.append([row["property"], str(row["window"]), _fmt(row["sigma_min"]),
                         f"[{row['worst_window'][0]:.4g}, {row['worst_window'][1]:.4g}]",
                         _fmt(row["sigma_continuous_min"]), _fmt(row["sigma_horizon"]),
                         _fmt(row["sigma_horizon_continuous"]), "yes" if row["lost"] else "no"])
        stdout_table(f"analysis: smallest scaled singular values (lost below analysis.rtol = {an.rtol:g})",
                     ["property", "window", "sampled", "worst window [s]", "continuous", "horizon",
                      "horizon, continuous", "lost"], rows)
    for line in an.messages():
        warn(f"analyze: {line}")
    if strict and an.losses():
        raise typer.Exit(1)


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def summary(an) -> dict:
    """The figures `dlqg analyze` prints: per property its worst window, the horizon, the lost stretches."""
    props = []
    for w in (an.reachability, an.reconstructibility):
        k = int(w.sigma.argmin())
        props.append({
            "property": w.kind, "window": w.window, "sigma_min": float(w.sigma[k]),
            "worst_window": [float(w.t_start[k]), float(w.t_end[k])],
            "sigma_continuous_min": float(w.sigma_continuous.min()), "sigma_horizon": w.sigma_horizon,
            "sigma_horizon_continuous": w.sigma_horizon_continuous,
            "lost": [list(x) for x in w.lost(an.rtol)]})
    return {"rtol": an.rtol, "properties": props}
