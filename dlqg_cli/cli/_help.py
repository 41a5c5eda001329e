"""How help looks: plain usage lines, argument rows without type noise, whole summaries.

Typer (0.29) writes required arguments as ``{CONFIG}`` in the usage line and
adds the Python type to each argument row (``CONFIG <path>``,
``ARTIFACT... <list[Path]>``); an argument with a metavar says what it is
already. These two display methods are the only ones changed.
"""

from __future__ import annotations

from typing import Any

from typer.core import TyperArgument

__all__ = ["install", "short_help", "CONTEXT_SETTINGS"]

#: ``-h`` as well as ``--help``, for the app and (inherited) every subcommand.
CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"]}


def _usage_display_name(self: TyperArgument) -> str:
    name = self.display_name_raw
    if self.nargs != 1 and not name.endswith("..."):
        name += "..."
    return name if self.required else f"[{name}]"


def _display_type_rich(self: TyperArgument, ctx: Any) -> str | None:
    if self.metavar is not None:
        return None
    return TyperArgument.display_type(self, ctx)


def install() -> None:
    """Patch the two display methods (idempotent)."""
    TyperArgument._usage_display_name = _usage_display_name  # type: ignore[method-assign]
    TyperArgument.display_type_rich = _display_type_rich  # type: ignore[method-assign]


def short_help(doc: str | None) -> str | None:
    """The whole first paragraph of a docstring, for ``dlqg --help`` (click cuts it at 45 characters)."""
    if not doc:
        return None
    first = doc.strip().split("\n\n", 1)[0]
    return " ".join(first.split())
