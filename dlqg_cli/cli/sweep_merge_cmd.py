"""``dlqg sweep-merge``: join the shard artifacts of one sweep into the whole sweep."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import JsonOpt, command, counted

__all__ = ["sweep_merge_command"]


@command(app, "sweep-merge")
def sweep_merge_command(
    ctx: typer.Context,
    shards: Annotated[list[Path], typer.Argument(metavar="SHARD.h5...", help="The artifacts of `dlqg sweep --shard I/K`.",
                                                 show_default=False)],
    output: Annotated[str, typer.Option("-o", "--output", metavar="FILE", help="Merged sweep artifact; the .md table and "
                                                                "the .png figure go beside it.")] = "sweep.h5",
    json_: JsonOpt = False,
) -> None:
    """Join the shards of one sweep: the result is the artifact an unsharded run writes.

    Refuses shards of different configs, grids, methods, runs, seeds or dlqg
    versions, a shard given twice, a set with shards missing, and a shard
    whose datasets or attributes no longer match the digests it recorded when
    it was written (changed since, even to a plausible value).

    \b
    Example:
      dlqg sweep CONFIG --sample-times 0.03,0.05,0.07,0.1 --shard 1/2 -o s1.h5   # one CI job
      dlqg sweep CONFIG --sample-times 0.03,0.05,0.07,0.1 --shard 2/2 -o s2.h5   # another
      dlqg sweep-merge s1.h5 s2.h5 -o sweep.h5
    """
    from ..sweep import merge_shards
    from .sweep_cmd import finish_sweep, sweep_outputs

    path = sweep_outputs(output, list(shards))
    table = merge_shards(shards)
    what = (f"sweep: {counted(len(table.points), 'point')} x {counted(len(table.methods), 'method')}, "
            f"{table.runs} runs each ({counted(len(shards), 'shard')})")
    finish_sweep(table, path, ctx, json_, what)
