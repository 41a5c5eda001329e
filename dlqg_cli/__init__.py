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
``sweep``, ``read``, ``Run``, and the result types ``Trajectory``, ``Linearization``,
``Design``, ``Simulation``, ``SweepTable``) are imported on first use, so ``import dlqg_cli``
stays as light as the command line needs. ``optimize``, ``linearize``,
``design``, ``simulate``, ``export`` and ``sweep`` are also this package's subpackages
(the numerical cores): those modules are callable, and calling one runs the
API function of its name (:mod:`dlqg_cli._stage_module`).
"""

__version__ = "0.1.0"

_API = ("load_config", "make_config", "override", "optimize", "linearize", "design", "simulate", "export", "run",
        "sweep", "read", "Run")
_RESULTS = {"Trajectory": "stages.trajectory", "Linearization": "stages.linearization", "Design": "stages.design",
            "Simulation": "stages.simulation", "SweepTable": "sweep.output"}
#: The submodules whose name is an API function too (each is a :class:`~dlqg_cli._stage_module.StageModule`).
_STAGES = ("optimize", "linearize", "design", "simulate", "export", "sweep")

__all__ = ["__version__", *_API, *_RESULTS]


def __getattr__(name):
    import importlib

    if name in _STAGES:  # not imported yet: the submodule (callable)
        return importlib.import_module(f"{__name__}.{name}")
    if name in _API:
        value = getattr(importlib.import_module(f"{__name__}.api"), name)
    elif name in _RESULTS:
        value = getattr(importlib.import_module(f"{__name__}.{_RESULTS[name]}"), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
