"""The compensator as freestanding C99: ``NAME.h`` and ``NAME.c``.

No allocation, no stdio, no libm (saturation is two comparisons), every
table ``static const``, every external name prefixed with ``NAME`` (macros
with ``NAME`` in capitals). The update law and its cost are those of
:mod:`dlqg_cli.export.tables`; the arithmetic order is the one
:func:`dlqg_cli.export.reference.run_controller` reproduces.
"""

from __future__ import annotations

import numpy as np

from .. import __version__
from .c_text import (RETURN_CODES, CSource, code_defines, comment_text, header_opening, initializer, sampling_comment,
                     sampling_table)
from .tables import ControllerTables, check_c_name

__all__ = ["c_source"]

_TABLE_DOC = {
    "u0": "nominal input u0_k", "y0": "nominal output y0_k", "L": "regulator gain L_k (u_k = u0_k - L_k xhat_k)",
    "H": "predictor gain H_k", "dxhat0": "xhat_0 = xbar_0 - x0(t_0)",
    "F": "F_k = Phi_k - Gamma_k L_k - H_k C_k", "Phi_minus_HC": "Phi_k - H_k C_k", "Gamma": "input matrix Gamma_k",
    "u_limit": "saturation |u_i| <= u_limit_i", "hold_u0": "hold: u_eq with f(x_final, u_eq) = 0",
    "hold_y0": "hold: y_eq = g(x_final)", "hold_L": "hold: stationary regulator gain",
    "hold_H": "hold: stationary predictor gain", "hold_F": "hold: Phi - Gamma L - H C",
    "hold_Phi_minus_HC": "hold: Phi - H C", "hold_Gamma": "hold: Gamma",
    "hold_shift": "hold: x0(t_N) - x_final, added to xhat by the update of sample N-1",
}


def _dims(key: str, P: str) -> list[str]:
    n, m, p, N = f"{P}_N_STATES", f"{P}_N_INPUTS", f"{P}_N_OUTPUTS", f"{P}_N_SAMPLES"
    return {
        "u0": [N, m], "y0": [N, p], "L": [N, m, n], "H": [N, n, p], "dxhat0": [n], "F": [N, n, n],
        "Phi_minus_HC": [N, n, n], "Gamma": [N, n, m], "u_limit": [m], "hold_u0": [m], "hold_y0": [p],
        "hold_L": [m, n], "hold_H": [n, p], "hold_F": [n, n], "hold_Phi_minus_HC": [n, n], "hold_Gamma": [n, m],
        "hold_shift": [n],
    }[key]


def _law_comment(tables: ControllerTables, P: str) -> str:
    sat = tables.saturated
    lines = [
        "Update law (the compensator of the design, exactly as `dlqg simulate` runs it), xhat = dxhat_k:",
        "",
        "  k < N:   u_k      = u0_k - L_k xhat_k" + ("    then clipped to |u_i| <= u_limit_i" if sat else ""),
    ]
    if sat:
        lines += ["           xhat_k+1 = (Phi_k - H_k C_k) xhat_k + Gamma_k (u_k - u0_k) + H_k (y_k - y0_k)",
                  "           (the tables Phi_minus_HC and Gamma)"]
    else:
        lines += ["           xhat_k+1 = F_k xhat_k + H_k (y_k - y0_k),  F_k = Phi_k - Gamma_k L_k - H_k C_k"]
    lines += ["           xhat_0   = dxhat_0 = xbar_0 - x0(t_0)"]
    if tables.hold is not None:
        lines += ["  k >= N:  the same law with the stationary tables " + P.lower() + "_hold_* about x_final",
                  "           (u0 = u_eq with f(x_final, u_eq) = 0, y0 = g(x_final)): holds the target;",
                  "           the update of sample N-1 adds " + P.lower() + "_hold_shift = x0(t_N) - x_final to xhat",
                  "           (from t_N on xhat is the deviation from x_final: the estimated state carries over)"]
    else:
        lines += ["  k >= N:  no hold law (design.hold = false): input/update return " + f"{P}_ERR_HORIZON"]
    lines += ["",
              "Each sample: at t_k apply the input of " + f"{P.lower()}_input" + " (computed from xhat_k before "
              "t_k: it needs no",
              "measurement of sample k), read y_k, then call " + f"{P.lower()}_update" + " before t_k+1."]
    return "\n".join(lines + sampling_comment(tables, P.lower()))


def c_source(tables: ControllerTables, name: str = "dlqg_controller", precision: str = "double") -> CSource:
    """Generate ``NAME.h`` and ``NAME.c`` for the controller.

    Parameters
    ----------
    tables : ControllerTables
    name : str
        Prefix of every C name (checked by :func:`~.tables.check_c_name`).
    precision : {"double", "float"}
        Type of the tables, the state and the API's ``u`` and ``y``.

    Returns
    -------
    CSource
    """
    name = check_c_name(name)
    if precision not in ("double", "float"):
        raise ValueError(f"precision must be 'double' or 'float', got {precision!r}")
    if tables.timed:  # a computation delay or the current estimator: input with y_k, then update
        from .c99_timed import timed_c_source

        return timed_c_source(tables, name, precision)
    P = name.upper()
    real = f"{name}_real"
    m, p = tables.m, tables.p
    madds, nbytes = tables.multiply_adds, tables.table_bytes(precision)
    sat, hold = tables.saturated, tables.hold is not None
    extra = (f"{p} subtractions (y - y0)" if not sat
             else f"{p + m} subtractions (y - y0, u - u0) and {2 * m} comparisons (clip)")
    opening = header_opening(tables, name, precision, _law_comment(tables, P), f"{madds} multiply-adds, plus {extra}")
    origin = comment_text(tables.source.name)
    codes = code_defines(P, RETURN_CODES)
    header = f"""\
{opening}
#define {P}_HAS_HOLD {int(hold)}  /* 1: a stationary law about x_final continues after k = N */
#define {P}_HAS_SATURATION {int(sat)}
#define {P}_MULTIPLY_ADDS {madds}  /* per sample */
#define {P}_TABLE_BYTES {nbytes}

{codes}

typedef {precision} {real};

typedef struct {{
    int k;                              /* sample index: the next input is u_k */
    {real} xhat[{P}_N_STATES];   /* predicted deviation dxhat_k from the nominal state x0(t_k) */
}} {name}_state;

/* k = 0, xhat = dxhat_0. */
void {name}_init({name}_state *s);

/* u_k = u0_k - L_k xhat_k{" (clipped)" if sat else ""}; needs no measurement of sample k. */
int {name}_input(const {name}_state *s, {real} u[{P}_N_INPUTS]);

/* After y_k: xhat_k+1 from xhat_k and y_k, then k += 1. */
int {name}_update({name}_state *s, const {real} y[{P}_N_OUTPUTS]);

#ifdef __cplusplus
}}
#endif

#endif /* {P}_H_INCLUDED */
"""
    tabs = tables.online_tables()
    decl = sampling_table(tables, name)
    for key, arr in tabs.items():
        dims = "".join(f"[{d}]" for d in _dims(key, P))
        decl.append(f"/* {_TABLE_DOC[key]} */\nstatic const {real} {name}_{key}{dims} = "
                    f"{initializer(np.asarray(arr), precision)};\n")
    body = _functions(name, P, real, sat, hold)
    source = f"""\
/*
 * {name}.c -- generated by dlqg {__version__} from {origin}; see {name}.h.
 * Tables are static const: they live in read-only memory (flash) on most targets.
 */
#include <limits.h>
#include "{name}.h"

{chr(10).join(decl)}
{body}"""
    return CSource(header=header, source=source, multiply_adds=madds, table_bytes=nbytes)


def _functions(name: str, P: str, real: str, sat: bool, hold: bool) -> str:
    n, m, p = f"{P}_N_STATES", f"{P}_N_INPUTS", f"{P}_N_OUTPUTS"
    mats = ["u0", "y0", "L", "H"] + (["Phi_minus_HC", "Gamma"] if sat else ["F"])
    rows = {"u0": "", "y0": "", "L": f"[{n}]", "H": f"[{p}]", "Phi_minus_HC": f"[{n}]", "Gamma": f"[{m}]",
            "F": f"[{n}]"}

    def select(arg: str, used: list[str]) -> str:
        """Checks, then pointers to this sample's tables (the time-varying ones, or the hold law after N)."""
        out = [f"    if (s == 0 || {arg} == 0) return {P}_ERR_NULL;",
               f"    if (s->k < 0) return {P}_ERR_STATE;"]
        if not hold:
            out.append(f"    if (s->k >= {P}_N_SAMPLES) return {P}_ERR_HORIZON;")
        used = [t for t in mats if t in used]
        if hold:
            for t in used:
                out.append(f"    const {real} (*{t}){rows[t]};" if rows[t] else f"    const {real} *{t};")
            tv = "\n".join(f"        {t} = {name}_{t}[s->k];" for t in used)
            hd = "\n".join(f"        {t} = {name}_hold_{t};" for t in used)
            out.append(f"    if (s->k < {P}_N_SAMPLES) {{\n{tv}\n    }} else {{\n{hd}\n    }}")
        else:
            for t in used:
                decl = f"(*{t}){rows[t]}" if rows[t] else f"*{t}"
                out.append(f"    const {real} {decl} = {name}_{t}[s->k];")
        return "\n".join(out)

    clip = ""
    if sat:
        clip = (f"        if (v > {name}_u_limit[i]) v = {name}_u_limit[i];\n"
                f"        else if (v < -{name}_u_limit[i]) v = -{name}_u_limit[i];\n")
    input_fn = f"""\
void {name}_init({name}_state *s)
{{
    int i;
    if (s == 0) return;
    s->k = 0;
    for (i = 0; i < {n}; ++i) s->xhat[i] = {name}_dxhat0[i];
}}

/* u = u0 - L xhat{", clipped" if sat else ""}: the sum L xhat is formed left to right, then subtracted. */
static void {name}_law(const {real} *u0, const {real} (*L)[{n}], const {real} *xhat, {real} *u)
{{
    int i, j;
    for (i = 0; i < {m}; ++i) {{
        {real} acc = L[i][0] * xhat[0];
        {real} v;
        for (j = 1; j < {n}; ++j) acc += L[i][j] * xhat[j];
        v = u0[i] - acc;
{clip}        u[i] = v;
    }}
}}

int {name}_input(const {name}_state *s, {real} u[{m}])
{{
{select("u", ["u0", "L"])}
    {name}_law(u0, L, s->xhat, u);
    return {P}_OK;
}}
"""
    if sat:
        core = f"""\
    {name}_law(u0, L, s->xhat, du);
    for (i = 0; i < {m}; ++i) du[i] -= u0[i];
    for (i = 0; i < {p}; ++i) dy[i] = y[i] - y0[i];
    for (i = 0; i < {n}; ++i) {{
        {real} a = Phi_minus_HC[i][0] * s->xhat[0];
        {real} g = Gamma[i][0] * du[0];
        {real} h = H[i][0] * dy[0];
        for (j = 1; j < {n}; ++j) a += Phi_minus_HC[i][j] * s->xhat[j];
        for (j = 1; j < {m}; ++j) g += Gamma[i][j] * du[j];
        for (j = 1; j < {p}; ++j) h += H[i][j] * dy[j];
        next[i] = (a + g) + h;
    }}
"""
        local = f"    {real} du[{m}], dy[{p}], next[{n}];"
    else:
        core = f"""\
    for (i = 0; i < {p}; ++i) dy[i] = y[i] - y0[i];
    for (i = 0; i < {n}; ++i) {{
        {real} a = F[i][0] * s->xhat[0];
        {real} h = H[i][0] * dy[0];
        for (j = 1; j < {n}; ++j) a += F[i][j] * s->xhat[j];
        for (j = 1; j < {p}; ++j) h += H[i][j] * dy[j];
        next[i] = a + h;
    }}
"""
        local = f"    {real} dy[{p}], next[{n}];"
    k_step = ("    if (s->k < INT_MAX) s->k += 1;  /* the hold law runs for ever; k stops at INT_MAX */\n"
              if hold else "    s->k += 1;\n")
    shift = (f"    if (s->k == {P}_N_SAMPLES - 1) {{  /* the hold law's xhat is about x_final */\n"
             f"        for (i = 0; i < {n}; ++i) s->xhat[i] += {name}_hold_shift[i];\n    }}\n") if hold else ""
    update_fn = f"""\

int {name}_update({name}_state *s, const {real} y[{p}])
{{
    int i, j;
{local}
{select("y", mats if sat else ["y0", "H", "F"])}
    for (i = 0; i < {p}; ++i) {{
        if (!(y[i] - y[i] == 0)) return {P}_ERR_MEASUREMENT;  /* NaN or infinite: y - y is not 0 */
    }}
{core}    for (i = 0; i < {n}; ++i) s->xhat[i] = next[i];
{shift}{k_step}    return {P}_OK;
}}
"""
    return input_fn + update_fn
