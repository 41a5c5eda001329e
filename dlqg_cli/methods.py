"""The compensator design methods (docs/mathematics.md 5.6), in a module light enough for the CLI to import."""

METHODS: tuple[str, ...] = ("digital", "discrete", "emulated")
"""``digital``: the paper's sampled-data LQG; ``discrete``: the discrete LQR of the
samples only; ``emulated``: Athans' continuous LQR applied at the samples."""
