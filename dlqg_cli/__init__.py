"""dlqg: digital (sampled-data) LQG control of nonlinear uncertain systems.

The pipeline is optimize -> linearize -> design -> simulate -> report; each
stage has a plain function at its core, a result type that reads and writes
its artifact (:mod:`dlqg_cli.stages`), and the ``dlqg`` command line
(:mod:`dlqg_cli.cli`) is a thin layer over them.

As a library (docs/api.md)::

    import dlqg_cli as dlqg

    cfg = dlqg.load_config("configs/ibm7535_angles.toml", overrides={"simulation.runs": 200})
    traj = dlqg.optimize(cfg)
    lin = dlqg.linearize(cfg, traj)
    des = dlqg.design(cfg, lin)
    sim = dlqg.simulate(cfg, des, runs=200, seed=1)

The names (:mod:`dlqg_cli.api`: ``load_config``, ``make_config``, ``override``,
``optimize``, ``linearize``, ``design``, ``simulate``, ``export``, ``run``,
``read``, ``Run``, and the result types ``Trajectory``, ``Linearization``,
``Design``, ``Simulation``) are imported on first use, so ``import dlqg_cli``
stays as light as the command line needs. ``optimize``, ``linearize``,
``design``, ``simulate`` and ``export`` are also this package's subpackages
(the numerical cores): those modules are callable, and calling one runs the
API function of its name (:class:`_StageModule`).
"""

import sys as _sys
import types as _types
from importlib.machinery import PathFinder as _PathFinder
from importlib.machinery import SourceFileLoader as _SourceFileLoader

__version__ = "0.1.0"

_API = ("load_config", "make_config", "override", "optimize", "linearize", "design", "simulate", "export", "run", "read",
        "Run")
_RESULTS = {"Trajectory": "trajectory", "Linearization": "linearization", "Design": "design",
            "Simulation": "simulation"}
#: The submodules whose name is an API function too.
_STAGES = ("optimize", "linearize", "design", "simulate", "export")

__all__ = ["__version__", *_API, *_RESULTS]


class _StageModule(_types.ModuleType):
    """A submodule named like a stage function of :mod:`dlqg_cli.api`: calling it calls that function."""

    def __call__(self, *args, **kwargs):
        """Run :mod:`dlqg_cli.api`'s function of this module's name (``dlqg.design(cfg, lin)``)."""
        from . import api

        return getattr(api, self.__name__.rpartition(".")[2])(*args, **kwargs)


class _StageLoader(_SourceFileLoader):
    def create_module(self, spec):
        return _StageModule(spec.name)


class _StageFinder:
    """Loads :data:`_STAGES` as :class:`_StageModule` (from source, as the path finder finds them)."""

    _names = frozenset(f"{__name__}.{name}" for name in _STAGES)

    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname not in cls._names:
            return None
        spec = _PathFinder.find_spec(fullname, path)
        if spec is not None and type(spec.loader) is _SourceFileLoader:
            spec.loader = _StageLoader(spec.loader.name, spec.loader.path)
        return spec


if not any(f is _StageFinder or getattr(f, "__qualname__", "") == "_StageFinder" for f in _sys.meta_path):
    _sys.meta_path.insert(0, _StageFinder)


def __getattr__(name):
    import importlib

    if name in _STAGES:  # not imported yet: the submodule (callable)
        return importlib.import_module(f"{__name__}.{name}")
    if name in _API:
        value = getattr(importlib.import_module(f"{__name__}.api"), name)
    elif name in _RESULTS:
        value = getattr(importlib.import_module(f"{__name__}.stages.{_RESULTS[name]}"), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
