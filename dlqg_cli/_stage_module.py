"""The module type of the modules whose name is an API function too.

:mod:`dlqg_cli.optimize`, :mod:`dlqg_cli.linearize`, :mod:`dlqg_cli.design`,
:mod:`dlqg_cli.simulate`, :mod:`dlqg_cli.export` and :mod:`dlqg_cli.sweep` are modules (the numerical
cores, their functions, their monkeypatching) and, as ``dlqg.design(cfg, lin)``,
the API's stage functions. Each sets its own class at the end of its source::

    sys.modules[__name__].__class__ = StageModule

(module ``__class__`` assignment, Python >= 3.5). This module imports nothing
heavy: every stage module imports it, the command line's start included.
"""

import types

__all__ = ["StageModule"]


class StageModule(types.ModuleType):
    """A module named like a stage function of :mod:`dlqg_cli.api`: calling it calls that function."""

    def __call__(self, *args, **kwargs):
        """Run :mod:`dlqg_cli.api`'s function of this module's name (``dlqg.design(cfg, lin)``)."""
        from . import api

        return getattr(api, self.__name__.rpartition(".")[2])(*args, **kwargs)
