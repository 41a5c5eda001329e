"""The stages' results: one type per stage, which knows its datasets and reads and writes itself.

=====================  ======================  =========================================
stage                  result                  module
=====================  ======================  =========================================
optimize               :class:`Trajectory`     :mod:`dlqg_cli.stages.trajectory`
linearize              :class:`Linearization`  :mod:`dlqg_cli.stages.linearization`
design                 :class:`Design`         :mod:`dlqg_cli.stages.design`
simulate               :class:`Simulation`     :mod:`dlqg_cli.stages.simulation`
=====================  ======================  =========================================

Each module holds its stage's dataset table (``DATASETS``: shapes, units,
descriptions; :mod:`dlqg_cli.schema` validates artifacts by it) and the
in-memory stage function, which takes the previous stage's result and a
config and returns its own. Files are written at the edge
(:meth:`~dlqg_cli.stages.base.StageResult.to_artifact`), by the CLI and
:func:`dlqg_cli.run`. This package imports nothing heavy at import time.
"""
