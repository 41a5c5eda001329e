"""What the sweep tests share: small configs and an exact comparison of sweep artifacts."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
LTI = str(ROOT / "configs" / "lti_double_integrator.toml")

# A stiff mass-spring-damper (natural frequency 10 rad/s): a second small LTI case beside the double integrator.
MSD = """
[model]
kind = "lti"
A = [[0.0, 1.0], [-100.0, -2.0]]
B = [[0.0], [1.0]]
[output]
measured = ["x1"]
[trajectory]
objective = "time"
x_initial = [0.0, 0.0]
x_final = [0.01, 0.0]
u_max = [2.0]
segments = 10
substeps = 10
[noise]
x0_mean = [0.0, 0.0]
Sigma0 = [1e-6, 1e-6]
Xi = [0.0, 1e-4]
Theta = [1e-6]
[cost]
Q0 = [1.0, 0.1]
R0 = [0.01]
F0 = [10.0, 1.0]
[simulation]
runs = 64
"""

#: Attributes that say when and how an artifact was made, not what it holds (the digests
#: cover the timings and the shard; the datasets they digest are compared one by one).
MAKING = {"created", "command", "shard", "datasets_sha256", "attributes_sha256"}


def sweep_contents(path: Path) -> dict:
    """Every dataset and attribute of a sweep artifact but the timings and the making."""
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        out |= {f"@{k}": v for k, v in f.attrs.items() if k not in MAKING}
    out.pop("seconds")
    return out


def assert_same_sweep(a: Path, b: Path) -> None:
    """Bit-identical results (NaN equal to NaN), and the same markdown table."""
    ca, cb = sweep_contents(a), sweep_contents(b)
    assert ca.keys() == cb.keys()
    for k in ca:
        x, y = np.asarray(ca[k]), np.asarray(cb[k])
        assert x.shape == y.shape and x.dtype == y.dtype, k
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), k  # exact: == on the bits but NaN
        else:
            assert np.array_equal(x, y), k
    strip = lambda p: "\n".join(l for l in p.read_text().splitlines() if "shard" not in l)  # noqa: E731,E741
    assert strip(a.with_suffix(".md")) == strip(b.with_suffix(".md"))
