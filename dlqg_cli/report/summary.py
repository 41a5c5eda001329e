"""The summary table and the Markdown of ``summary.md``: plain text from checked artifacts.

Nothing here depends on when or where the artifacts were written, so a re-run
that reproduces the same numbers writes the same bytes (the committed
``results/`` stay clean under ``git status``).
"""

from __future__ import annotations

import json
import numpy as np

from ..artifacts import Artifact, data_digest
from .inputs import ReportInputs, names, units

__all__ = ["summary_rows", "summary_markdown", "markdown_table", "READING_NOTES"]


def _quantities(labels: list[str], values, unit_list: list[str], digits: int = 3) -> str:
    """``theta1 0.12 rad, theta2 0.3 rad`` (no unit where there is none)."""
    return ", ".join(f"{a} {_fmt(v, digits)}" + (f" {u}" if u else "") for a, v, u in zip(labels, values, unit_list))


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.{digits}g}"


def _differences(c: Artifact) -> list[tuple[str, str]]:
    """Rows saying where the simulated plant or noise is not what the design assumed.

    From the simulate artifact's ``plant_overrides`` / ``plant_differs`` and
    ``noise_differs`` (the ``[simulation]`` keys whose truth differs from
    ``[noise]``; their values come from its config) and ``Xi_convention``;
    artifacts without them give no rows.
    """
    import tomllib

    rows = []
    overrides = c.attrs.get("plant_overrides")
    overrides = overrides if isinstance(overrides, dict) else {}
    if overrides or c.attrs.get("plant_differs") is True:
        rows.append(("simulated plant differs from the design",
                     ", ".join(f"{k} = {json.dumps(v)}" for k, v in sorted(overrides.items())) or "yes"))
    noise = c.attrs.get("noise_differs")
    if isinstance(noise, str):
        noise = [noise]
    if isinstance(noise, list) and noise:
        try:
            simulation = tomllib.loads(c.config_toml).get("simulation", {})
        except (tomllib.TOMLDecodeError, ValueError):
            simulation = {}
        rows.append(("simulated noise differs from the design",
                     ", ".join(f"{k} = {json.dumps(simulation[k])}" if k in simulation else str(k) for k in noise)))
    convention = c.attrs.get("Xi_convention")
    if isinstance(convention, str) and convention:
        rows.append(("noise convention (how Xi is read)", convention))
    return rows


def _horizon_rows(c: Artifact, t) -> list[tuple[str, str]]:
    """Final time and samples; after ``simulate --hold-time`` the designed horizon and the hold apart."""
    K = c.attrs.get("hold_samples")
    if not isinstance(K, (int, np.integer)) or not 0 < K < t.size - 1:
        return [("final time t_f", f"{_fmt(t[-1] - t[0], 7)} s"), ("samples N", str(t.size - 1))]
    N = t.size - 1 - int(K)
    return [("final time t_f", f"{_fmt(t[N] - t[0], 7)} s"), ("samples N", str(N)),
            ("hold after t_f (stationary law)", f"{_fmt(t[-1] - t[N], 7)} s, {int(K)} samples"),
            ("simulated horizon", f"{_fmt(t[-1] - t[0], 7)} s, {t.size - 1} samples")]


def summary_rows(inputs: ReportInputs) -> list[tuple[str, str]]:
    """The summary table: (quantity, value) rows, values formatted for people."""
    c = inputs.closed
    t = c["t_samples"]
    n = c["runs/final_error"].shape[1]
    m = c["runs/peak_input"].shape[1]
    sn, su = names(c, "state", n), units(c, "state", n)
    inn, iu = names(c, "input", m), units(c, "input", m)
    T = np.diff(t)
    rows: list[tuple[str, str]] = [
        ("design method", str(c.attrs.get("method", "n/a"))),
        *([("controller timing (design.estimator, design.delay)",
            f"{c.attrs['estimator']} estimator, input written {_fmt(float(c.attrs['delay']) * 1e3)} ms after "
            "each sample")] if "estimator" in c.attrs else []),
        ("sample time", f"{_fmt(T.mean() * 1e3)} ms" + ("" if np.allclose(T, T[0]) else " (mean; not equidistant)")),
        *_horizon_rows(c, t),
        ("Monte-Carlo runs", str(c["runs/cost"].size)),
        *([("diverged runs (left out of the statistics)", f"{int(c.attrs['diverged_runs'])} of {c.attrs['runs']}")]
          if c.attrs.get("diverged_runs") else []),
        *_differences(c),
        ("predicted expected cost (linear)", _fmt(c.attrs.get("predicted_cost"), 6)),
        ("Monte-Carlo mean cost",
         f"{_fmt(c.attrs.get('mean_cost'), 6)} ± {_fmt(c.attrs.get('cost_standard_error'), 2)} (standard error)"),
        ("z-score (MC - predicted) / SE", _fmt(c.attrs.get("z_score"), 3)),
    ]
    fe = c["runs/final_error"]
    rows.append(("final-state error, RMS", _quantities(sn, np.sqrt(np.mean(fe**2, axis=0)), su)))
    md = c["runs/max_deviation"]
    rows.append(("largest deviation incl. between samples, mean over runs", _quantities(sn, md.mean(axis=0), su)))
    rows.append(("largest deviation, worst run", _quantities(sn, md.max(axis=0), su)))
    peak = c["runs/peak_input"].max(axis=0)
    # the actuator limit where the simulation clips the inputs, else the planning bound u_max
    limit = c.attrs.get("u_limit")
    bound = c.attrs.get("u_max") if limit is None else limit
    bound = None if bound is None else np.atleast_1d(np.asarray(bound, dtype=float))
    rows.append(("peak input, worst run (" + ("bound" if limit is None else "actuator limit") + ")",
                 ", ".join(f"{a} {_fmt(v, 4)}" + (f" ({_fmt(bound[i], 4)})" if bound is not None else "")
                           + (f" {u}" if u else "") for i, (a, v, u) in enumerate(zip(inn, peak, iu)))))
    if inputs.open is not None:
        o = inputs.open
        ofe = np.sqrt(np.mean(o["runs/final_error"] ** 2, axis=0))
        rows.append(("open loop: predicted cost (linear, zero gains)", _fmt(o.attrs.get("predicted_cost"), 6)))
        rows.append(("open loop: Monte-Carlo mean cost",
                     f"{_fmt(o.attrs.get('mean_cost'), 6)} ± {_fmt(o.attrs.get('cost_standard_error'), 2)}"))
        rows.append(("open loop: final-state error, RMS", _quantities(sn, ofe, su)))
    return rows


READING_NOTES = """\
How to read this:

- *predicted expected cost* is the exact expected value of the cost (eq. 9) for the
  **linearised** plant under this compensator; the Monte-Carlo mean is measured
  on the **nonlinear** plant. The z-score says how many standard errors apart they are:
  near 0 the linearisation holds; a large positive z means the noise drives the plant
  where its linearisation is poor (scale Sigma0, Xi, Theta down and the gap closes).
- *largest deviation incl. between samples* is taken over every integration node, so it
  shows inter-sample behaviour the sampled measurements never see.
- *peak input* is the largest |u| applied. The ideal input of a time-optimal trajectory
  sits on its bound, so every correction du pushes past it: the bounds of the optimisation
  must be conservative to leave room for feedback (paper section 5), or set
  `simulation.u_limit` to model actuator saturation.
- *open loop* applies the ideal input alone (paper figure 9); its linear prediction uses
  zero gains and can be far off, since the open-loop deviations grow large.
"""


def markdown_table(rows: list[tuple[str, str]]) -> str:
    lines = ["| quantity | value |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines) + "\n"


def summary_markdown(rows: list[tuple[str, str]], inputs: ReportInputs) -> str:
    """The text of ``summary.md``."""
    sources = "\n".join(f"- `{a.path.name}` ({a.stage}, data sha256 `{data_digest(a.data)[:12]}`)" for a in inputs.all)
    return (f"# Summary\n\n{markdown_table(rows)}\n{READING_NOTES}\nMade from (the digests are of each "
            f"artifact's datasets, so a re-run with the same numbers has the same digests):\n\n{sources}\n")
