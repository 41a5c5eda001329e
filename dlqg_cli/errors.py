"""The exception hierarchy of dlqg.

The library raises these and never prints or exits; the CLI maps each class to
an exit code in one place (:mod:`dlqg_cli.cli`).

======================  ====  ==========================================
class                   exit  meaning
======================  ====  ==========================================
:class:`NumericalError`   1   a solver did not converge, a Riccati step
                              broke down, a target is unreachable
:class:`ConfigError`      2   bad usage, bad config file or bad value
:class:`ArtifactError`    3   an input artifact is unreadable or wrong
:class:`ModelError`       1   a user model's own code raised
======================  ====  ==========================================

Without an exception class: 130 Ctrl-C, 143 SIGTERM (128 + the signal, as a
shell reports it; :mod:`dlqg_cli.interrupt`), 141 stdout a closed pipe.
"""

from __future__ import annotations

__all__ = ["DlqgError", "NumericalError", "ConfigError", "ArtifactError", "ModelError"]


class DlqgError(Exception):
    """Base class of every error dlqg reports to its user."""

    exit_code: int = 1


class NumericalError(DlqgError):
    """A numerical method failed (no convergence, a breakdown, infeasibility)."""

    exit_code = 1


class ConfigError(DlqgError):
    """Bad usage: a config file, a key or a value is not what was expected.

    Parameters
    ----------
    message : str
        What was expected and what was found.
    key : str, optional
        Dotted config key, e.g. ``"noise.Theta"``.
    source : str, optional
        The file (or ``--set``) the value came from.
    """

    exit_code = 2

    def __init__(self, message: str, *, key: str | None = None, source: str | None = None):
        self.message = message
        self.key = key
        self.source = source
        super().__init__(self._format())

    def _format(self) -> str:
        parts = [p for p in (self.source, self.key) if p]
        return ": ".join([*parts, self.message])

    def with_source(self, source: str) -> "ConfigError":
        """A copy of this error that names *source* (unless it names one already)."""
        if self.source:
            return self
        return ConfigError(self.message, key=self.key, source=source)


class ArtifactError(DlqgError):
    """An input artifact is not HDF5, truncated, of the wrong stage or schema, or incomplete."""

    exit_code = 3

    def __init__(self, path: object, message: str):
        self.path = str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}")


class ModelError(DlqgError):
    """A user model's own code raised while dlqg called it.

    Parameters
    ----------
    model : str
        The model kind, ``package.module:factory``.
    call : str
        What was called, e.g. ``"f(x, u, t)"`` with the shapes.
    error : BaseException
        What the model raised.
    returned : bool
        The model did not raise but returned something unusable, described by
        *error*'s message (e.g. NaN for finite arguments).
    """

    exit_code = 1

    def __init__(self, model: str, call: str, error: BaseException, *, returned: bool = False):
        self.model, self.call, self.error = model, call, error
        if returned:
            super().__init__(f"the model {model} returned {error} (expected finite numbers)")
        else:
            super().__init__(f"the model {model} raised in {call}: {type(error).__name__}: {error}")
