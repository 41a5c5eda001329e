"""dlqg: digital (sampled-data) LQG control of nonlinear uncertain systems.

The pipeline is optimize -> linearize -> design -> simulate -> report; each
stage is one module of this package with a plain function at its core, and
the ``dlqg`` command line (:mod:`dlqg_cli.cli`) is a thin layer over them.
"""

__version__ = "0.1.0"
