"""Where a sweep writes: its artifact, and the .md table and .png figure beside it, checked before any work."""

from __future__ import annotations

from pathlib import Path

__all__ = ["sweep_outputs"]


def sweep_outputs(text: str, inputs: list[Path]) -> Path:
    """The sweep artifact's path, checked before any work; its .md and .png go beside it.

    The checks of every stage's ``-o`` (:func:`~dlqg_cli.artifacts.check_output`:
    not an input, not DIR/, not a directory, device or FIFO, writable) hold for
    all three files; and an ``-o`` ending in .md or .png is refused, since the
    table or figure would overwrite the artifact just written.
    """
    from ..artifacts import check_output
    from ..errors import ConfigError

    output = check_output(text, inputs, suggest="sweep.h5")
    if output.suffix.lower() in (".md", ".png"):
        raise ConfigError(f"names the sweep artifact (e.g. sweep.h5), not its {output.suffix} file: the .md table "
                          "and the .png figure are written beside it", source=text)
    for beside in (output.with_suffix(".md"), output.with_suffix(".png")):
        check_output(str(beside), inputs)
        if beside.exists() and not _written_by_a_sweep(beside, output):
            # the user named OUTPUT, not these: an existing file of theirs must not vanish silently
            what = "table" if beside.suffix == ".md" else "figure"
            raise ConfigError(f"exists and is not a dlqg sweep's {what} (a sweep writes its .md table and .png "
                              f"figure beside -o {output.name}): move it or choose another -o", source=str(beside))
    return output


def _written_by_a_sweep(beside: Path, output: Path) -> bool:
    """Whether ``beside`` (OUTPUT's .md or .png) is a sweep's: a table that starts as the sweep's
    tables do, or a figure beside such a table or beside a sweep artifact."""
    from ..sweep.output import TABLE_TITLE

    md = beside.with_suffix(".md")
    try:
        with open(md, encoding="utf-8", errors="replace") as f:
            if f.readline().startswith(TABLE_TITLE):
                return True
    except OSError:
        pass
    if beside.suffix == ".md":
        return False
    try:
        import h5py

        with h5py.File(output, "r") as f:
            return f.attrs.get("dlqg_stage") == "sweep"
    except (OSError, ValueError):
        return False
