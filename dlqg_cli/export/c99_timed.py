"""The C99 of a design for a computation delay or the current estimator (docs/mathematics.md 5.8).

The timed law of :mod:`dlqg_cli.export.tables` in two calls per sample:
``NAME_input(&s, y, u)`` at ``t_k`` with ``y_k`` gives ``u_k`` to write at
``t_k + delay``; ``NAME_update(&s)`` after the write and before ``t_{k+1}``
predicts ``xhat_{k+1}``. Each sum is formed left to right in the order
:class:`dlqg_cli.simulate.controller.TimedCompensator` forms it. The same
promises as :mod:`.c99`: freestanding, no allocation, no stdio, no libm,
every table ``static const``, nothing changed on an error.
"""

from __future__ import annotations

import numpy as np

from .. import __version__
from .c_text import (RETURN_CODES, CSource, code_defines, comment_text, header_opening, initializer, literal,
                     sampling_comment, sampling_table)
from .tables import ControllerTables

__all__ = ["timed_c_source", "ORDER_CODE"]

#: The timed law's extra return code: the two calls out of turn.
ORDER_CODE = ("ERR_ORDER", -5, "input and update out of turn: call input at t_k, then update, once each per sample; "
                               "nothing was written or changed")

_DOC = {
    "u0": "nominal input u0_k", "y0": "nominal output y0_k", "L": "regulator gain L_k on the estimate",
    "Lu": "gain Lu_k on the input still held (u_k = u0_k - (L_k xu + Lu_k du_k-1))", "H": "predictor gain H_k",
    "dxhat0": "xhat_0 = xbar_0 - x0(t_0)", "Phi_minus_HC": "Phi_k - H_k C_k",
    "Gamma1": "Gamma1_k: response at t_k+1 to du_k-1 held on [t_k, t_k + delay)",
    "Gamma2": "Gamma2_k: response at t_k+1 to du_k held on [t_k + delay, t_k+1)",
    "K": "current-estimator filter gain K_k", "C": "output matrix C_k", "u_limit": "saturation |u_i| <= u_limit_i",
}


def _dims(key: str, P: str) -> list[str]:
    n, m, p, N = f"{P}_N_STATES", f"{P}_N_INPUTS", f"{P}_N_OUTPUTS", f"{P}_N_SAMPLES"
    return {"u0": [N, m], "y0": [N, p], "L": [N, m, n], "Lu": [N, m, m], "H": [N, n, p], "dxhat0": [n],
            "Phi_minus_HC": [N, n, n], "Gamma1": [N, n, m], "Gamma2": [N, n, m], "K": [N, n, p], "C": [N, p, n],
            "u_limit": [m]}[key]


def _law(tables: ControllerTables, P: str) -> str:
    p_ = P.lower()
    d = literal(tables.delay, "double")
    sat = "    then clipped to |u_i| <= u_limit_i" if tables.saturated else ""
    est = ("  xu   = xhat_k + K_k (dy - C_k xhat_k)       the current estimate: it uses y_k" if tables.current else
           "  xu   = xhat_k                               the predictor: u_k does not use y_k")
    return "\n".join([
        f"Update law ({tables.estimator} estimator, computation delay {d} s: exactly as `dlqg simulate` runs it),",
        "xhat = dxhat_k the predicted deviation from x0(t_k), du_prev = du_k-1 the deviation written before:",
        "",
        f"  at t_k, with y_k:  {p_}_input(&s, y, u)",
        "  dy   = y_k - y0_k",
        est,
        "  u_k  = u0_k - (L_k xu + Lu_k du_prev)" + sat,
        f"  write u_k at t_k + {P}_DELAY; the plant holds u_k-1 until then (u0_0 before t_0 + {P}_DELAY)",
        f"  after the write, before t_k+1:  {p_}_update(&s)",
        "  du_k     = u_k - u0_k",
        "  xhat_k+1 = (Phi_k - H_k C_k) xhat_k + Gamma1_k du_prev + Gamma2_k du_k + H_k dy;   du_prev = du_k",
        "  xhat_0 = dxhat_0 = xbar_0 - x0(t_0), du_prev = 0",
        f"  k >= N: the compensator ends; input/update return {P}_ERR_HORIZON",
        "",
        "The loop on the target:",
        f"  {p_}_init(&s);",
        "  for (;;) {",
        "      wait_until(t_k); read_sensors(y);                    -- y_k at t_k",
        f"      if ({p_}_input(&s, y, u) != {P}_OK) break;",
        f"      wait_until(t_k + {P}_DELAY); write_actuators(u);    -- u_k at t_k + delay",
        f"      {p_}_update(&s);                                  -- before t_k+1",
        "  }",
        *sampling_comment(tables, p_),
    ])


def timed_c_source(tables: ControllerTables, name: str, precision: str) -> CSource:
    """``NAME.h`` and ``NAME.c`` of the timed law (see :func:`.c99.c_source` for the arguments)."""
    P = name.upper()
    real = f"{name}_real"
    madds, nbytes = tables.multiply_adds, tables.table_bytes(precision)
    origin = comment_text(tables.source.name)
    codes = code_defines(P, (*RETURN_CODES, ORDER_CODE))
    header = f"""\
{header_opening(tables, name, precision, _law(tables, P), f"{madds} multiply-adds")}
#define {P}_DELAY {literal(tables.delay, "double")}  /* s: write u_k this long after sampling y_k */
#define {P}_CURRENT_ESTIMATOR {int(tables.current)}  /* 1: u_k uses y_k */
#define {P}_HAS_HOLD 0
#define {P}_HAS_SATURATION {int(tables.saturated)}
#define {P}_MULTIPLY_ADDS {madds}  /* per sample */
#define {P}_TABLE_BYTES {nbytes}

{codes}

typedef {precision} {real};

typedef struct {{
    int k;                              /* sample index: the next input is u_k */
    {real} xhat[{P}_N_STATES];   /* predicted deviation dxhat_k from the nominal state x0(t_k) */
    {real} xu[{P}_N_STATES];     /* the estimate u_k uses (after input; xhat otherwise) */
    {real} dy[{P}_N_OUTPUTS];    /* y_k - y0_k, kept by input for update */
    {real} du[{P}_N_INPUTS];     /* u_k - u0_k as written */
    {real} du_prev[{P}_N_INPUTS];  /* u_k-1 - u0_k-1: what the plant holds until t_k + DELAY */
    int phase;                          /* 0: input is next, 1: update is next */
}} {name}_state;

/* k = 0, xhat = dxhat_0, du_prev = 0. */
void {name}_init({name}_state *s);

/* At t_k with y_k: u_k{" (clipped)" if tables.saturated else ""}, to write at t_k + {P}_DELAY. */
int {name}_input({name}_state *s, const {real} y[{P}_N_OUTPUTS], {real} u[{P}_N_INPUTS]);

/* After u_k is written, before t_k+1: xhat_k+1, then k += 1. */
int {name}_update({name}_state *s);

#ifdef __cplusplus
}}
#endif

#endif /* {P}_H_INCLUDED */
"""
    decl = sampling_table(tables, name)
    for key, arr in tables.online_tables().items():
        dims = "".join(f"[{d}]" for d in _dims(key, P))
        decl.append(f"/* {_DOC[key]} */\nstatic const {real} {name}_{key}{dims} = "
                    f"{initializer(np.asarray(arr), precision)};\n")
    source = f"""\
/*
 * {name}.c -- generated by dlqg {__version__} from {origin}; see {name}.h.
 * Tables are static const: they live in read-only memory (flash) on most targets.
 */
#include "{name}.h"

{chr(10).join(decl)}
{_functions(name, P, real, tables.saturated, tables.current)}"""
    return CSource(header=header, source=source, multiply_adds=madds, table_bytes=nbytes)


def _sum(out: str, M: str, x: str, cols: str, real: str) -> str:
    """``real out = M[i][0] * x[0]; ... += M[i][j] * x[j]`` left to right (row ``i``)."""
    return (f"        {real} {out} = {M}[i][0] * {x}[0];\n"
            f"        for (j = 1; j < {cols}; ++j) {out} += {M}[i][j] * {x}[j];\n")


def _functions(name: str, P: str, real: str, sat: bool, current: bool) -> str:
    n, m, p = f"{P}_N_STATES", f"{P}_N_INPUTS", f"{P}_N_OUTPUTS"

    def tab(t: str, row: str) -> str:
        return f"    const {real} (*{t}){row} = {name}_{t}[s->k];" if row else f"    const {real} *{t} = {name}_{t}[s->k];"

    clip = (f"        if (v > {name}_u_limit[i]) v = {name}_u_limit[i];\n"
            f"        else if (v < -{name}_u_limit[i]) v = -{name}_u_limit[i];\n") if sat else ""
    checks = (f"    if (s->k < 0) return {P}_ERR_STATE;\n"
              f"    if (s->k >= {P}_N_SAMPLES) return {P}_ERR_HORIZON;\n")
    if current:
        estimate = f"""\
{tab("K", f"[{p}]")}
{tab("C", f"[{n}]")}
    for (i = 0; i < {p}; ++i) {{
{_sum("c", "C", "s->xhat", n, real)}        innov[i] = s->dy[i] - c;
    }}
    for (i = 0; i < {n}; ++i) {{
{_sum("a", "K", "innov", p, real)}        s->xu[i] = a + s->xhat[i];
    }}
"""
        local = f"    {real} innov[{p}];\n"
    else:
        estimate = f"    for (i = 0; i < {n}; ++i) s->xu[i] = s->xhat[i];\n"
        local = ""
    return f"""\
void {name}_init({name}_state *s)
{{
    int i;
    if (s == 0) return;
    s->k = 0;
    s->phase = 0;
    for (i = 0; i < {n}; ++i) s->xhat[i] = s->xu[i] = {name}_dxhat0[i];
    for (i = 0; i < {p}; ++i) s->dy[i] = 0;
    for (i = 0; i < {m}; ++i) s->du[i] = s->du_prev[i] = 0;
}}

int {name}_input({name}_state *s, const {real} y[{p}], {real} u[{m}])
{{
    int i, j;
{local}    if (s == 0 || y == 0 || u == 0) return {P}_ERR_NULL;
{checks}    if (s->phase != 0) return {P}_ERR_ORDER;
    for (i = 0; i < {p}; ++i) {{
        if (!(y[i] - y[i] == 0)) return {P}_ERR_MEASUREMENT;  /* NaN or infinite: y - y is not 0 */
    }}
    {{
{tab("u0", "")}
{tab("y0", "")}
{tab("L", f"[{n}]")}
{tab("Lu", f"[{m}]")}
    for (i = 0; i < {p}; ++i) s->dy[i] = y[i] - y0[i];
{estimate}    for (i = 0; i < {m}; ++i) {{
        {real} v;
{_sum("a", "L", "s->xu", n, real)}{_sum("b", "Lu", "s->du_prev", m, real)}        v = u0[i] - (a + b);
{clip}        u[i] = v;
        s->du[i] = v - u0[i];
    }}
    }}
    s->phase = 1;
    return {P}_OK;
}}

int {name}_update({name}_state *s)
{{
    int i, j;
    {real} next[{n}];
    if (s == 0) return {P}_ERR_NULL;
{checks}    if (s->phase != 1) return {P}_ERR_ORDER;
    {{
{tab("Phi_minus_HC", f"[{n}]")}
{tab("Gamma1", f"[{m}]")}
{tab("Gamma2", f"[{m}]")}
{tab("H", f"[{p}]")}
    for (i = 0; i < {n}; ++i) {{
{_sum("a", "Phi_minus_HC", "s->xhat", n, real)}{_sum("g1", "Gamma1", "s->du_prev", m, real)}\
{_sum("g2", "Gamma2", "s->du", m, real)}{_sum("h", "H", "s->dy", p, real)}        next[i] = ((a + g1) + g2) + h;
    }}
    }}
    for (i = 0; i < {n}; ++i) s->xhat[i] = s->xu[i] = next[i];
    for (i = 0; i < {m}; ++i) s->du_prev[i] = s->du[i];
    s->phase = 0;
    s->k += 1;
    return {P}_OK;
}}
"""
