"""The compensator design methods (docs/mathematics.md 5.6), in a module light enough for the CLI to import."""

METHODS: tuple[str, ...] = ("digital", "discrete", "emulated")
"""``digital``: the paper's sampled-data LQG; ``discrete``: the discrete LQR of the
samples only; ``emulated``: Athans' continuous LQR applied at the samples."""

DELAYED_FORM: tuple[str, ...] = ("digital", "discrete")
"""The methods with a design for a computation delay ``design.delay > 0``: the continuous-time
law of ``emulated`` has no state for the input still being held."""

ESTIMATORS: tuple[str, ...] = ("predictor", "current")
"""The estimate the input uses (docs/mathematics.md 5.8): ``predictor``, the paper's one-step
prediction from ``y_0 .. y_{k-1}``; ``current``, the filtered estimate from ``y_0 .. y_k``."""
