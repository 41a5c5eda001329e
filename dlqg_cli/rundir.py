"""A results directory replaced whole or not at all: how ``dlqg run`` writes.

The run is built in a temporary directory beside the target,
``.<name>.dlqg-<pid>-<hex>.tmp``, and swapped in only when every stage
succeeded. A failure or Ctrl-C removes the temporary and leaves the old
directory as it was: never new artifacts beside a stale simulation and a
report of another controller. A temporary left by a killed run (its pid no
longer runs) is removed by the next run into the same directory.

The old directory is replaced, not merged into: anything in it that a run
did not write would be lost, so such a directory is refused up front.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

from .artifacts import check_output, is_temporary_of, remove_stale_temporaries, temporary_name
from .errors import ConfigError
from .interrupt import committing, forget_under, shielded

__all__ = ["staged_directory", "swap_in", "refuse_foreign"]


def _foreign_entries(directory: Path, ours: set[str]) -> list[str]:
    try:
        names = sorted(os.listdir(directory))
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise ConfigError(f"cannot read the results directory: {exc.strerror or exc}", source=str(directory)) from None
    # leftovers of killed writers inside it are garbage, not the user's
    return [n for n in names if n not in ours and not any(is_temporary_of(n, directory / f) for f in ours)]


def refuse_foreign(directory: Path, foreign: list[str], whose: str, why: str) -> None:
    """The rule of every command that writes into a directory: it never replaces or removes a file
    there that dlqg did not write. Raise (before any work) when ``foreign`` names some.

    Parameters
    ----------
    directory : Path
    foreign : list of str
        The entries of ``directory`` the command would lose that are not dlqg's.
    whose : str
        What they are, e.g. ``"which `dlqg run` does not write"``.
    why : str
        How they would be lost, e.g. ``"the run replaces the whole directory"``.

    Raises
    ------
    ConfigError
        Naming ``directory``, the first such entry and how many more.
    """
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise ConfigError(f"holds {foreign[0]!r}{more}, {whose}: {why}, so choose "
                          "another -o or move it away", source=str(directory))


@contextmanager
def staged_directory(outdir: str | Path, ours: Iterable[str], inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Yield a fresh temporary directory; on success it replaces ``outdir``.

    Parameters
    ----------
    outdir : path
        The results directory (created, or replaced whole).
    ours : iterable of str
        The file names a run writes there. An existing ``outdir`` holding
        anything else is refused (it would be lost in the swap).
    inputs : iterable of path
        The command's inputs (its config): none may be ``outdir`` or in it.

    Raises
    ------
    ConfigError
        ``outdir`` is a file, a device, unwritable, holds files a run does not
        write, or holds an input; checked before the caller does any work.
    """
    out = check_output(outdir, kind="directory")
    if out.is_symlink():  # swap the directory it points to, not the link
        out = out.resolve()
    ours = set(ours)
    if out.is_dir():
        for inp in inputs:
            try:
                inside = Path(inp).resolve().is_relative_to(out.resolve())
            except OSError:
                continue
            if inside:
                raise ConfigError(f"holds the input {inp}: replacing the directory would destroy it",
                                  source=str(out))
        refuse_foreign(out, _foreign_entries(out, ours), "which `dlqg run` does not write",
                       "the run replaces the whole directory")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(out)
        tmp = out.parent / temporary_name(out)
        tmp.mkdir()
    except OSError as exc:
        raise ConfigError(f"cannot write here: {exc.strerror or exc}", source=str(out)) from None
    try:
        yield tmp
        swap_in(tmp, out)
        forget_under(tmp)  # renamed: those files are reported under out
    except BaseException:
        with shielded():  # a second Ctrl-C must not leave the temporary directory behind
            shutil.rmtree(tmp, ignore_errors=True)
        forget_under(tmp)  # what was committed into it is gone with it
        raise


def swap_in(new: Path, target: Path) -> None:
    """Put directory ``new`` at ``target``, moving an existing ``target`` aside and removing it.

    The two renames are one commit (:func:`dlqg_cli.interrupt.committing`):
    not begun after a Ctrl-C or SIGTERM, even one swallowed where it landed,
    and not interrupted between them (which would leave no directory at
    ``target``). It is the run's last: a signal during it is deferred.
    """
    old = target.parent / temporary_name(target)
    try:
        with committing(target, final=True):
            had_old = target.exists()
            if had_old:
                os.rename(target, old)
            try:
                os.rename(new, target)
            except OSError:
                if had_old:
                    os.rename(old, target)
                raise
    except OSError as exc:
        raise ConfigError(f"cannot replace the results directory: {exc.strerror or exc}", source=str(target)) from None
    if had_old:
        shutil.rmtree(old, ignore_errors=True)  # if interrupted, the next run removes it (its pid is gone)
