"""What the C files of both laws share: comment-safe text, C literals, the sampling and the header's opening.

:mod:`.c99` writes the paper's law, :mod:`.c99_timed` the law for a computation delay or the
current estimator; both build their ``NAME.h`` on :func:`header_opening` and their return codes
on :data:`RETURN_CODES`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from .tables import ControllerTables

__all__ = ["RETURN_CODES", "CSource", "comment_text", "literal", "initializer", "sampling_defines", "sampling_table",
           "sampling_comment", "header_opening", "code_defines", "box"]

#: (suffix, value, meaning) of every return code; 0 is success.
RETURN_CODES = (
    ("OK", 0, "success"),
    ("ERR_HORIZON", -1, "k >= N_SAMPLES and the design has no hold law (design.hold = false): "
                        "the compensator ends at t_N; nothing was written or changed"),
    ("ERR_STATE", -2, "the state is corrupt (k < 0): call init first; nothing was written or changed"),
    ("ERR_NULL", -3, "a pointer argument is NULL"),
    ("ERR_MEASUREMENT", -4, "a measurement is NaN or infinite; the state was not changed"),
)


@dataclass(frozen=True)
class CSource:
    """The generated files and what the header comment says about them.

    Attributes
    ----------
    header, source : str
        Text of ``NAME.h`` and ``NAME.c``.
    multiply_adds : int
        Per sample, input and update together.
    table_bytes : int
        Of the ``static const`` tables in this precision.
    """

    header: str
    source: str
    multiply_adds: int
    table_bytes: int


def comment_text(text: str) -> str:
    """``text`` made safe to paste into one line of a C ``/* ... */`` comment.

    Names, units, the artifact's file name and its method come from files a
    user (or an attacker) wrote; only the comments of the generated C show
    them. The result is printable ASCII on one line: every other character
    (newlines, other control characters, anything beyond ASCII) is written as
    ``<U+XXXX>``, a backslash as ``<U+005C>`` (no line splice), and the pairs
    ``*/``, ``/*`` and ``??`` (a trigraph's start) get a space between them,
    so the text can neither end the comment, open a nested one (``-Wcomment``)
    nor change a later line.
    """
    out = "".join(c if " " <= c <= "~" and c != "\\" else f"<U+{ord(c):04X}>" for c in str(text))
    while True:
        safe = out.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")
        if safe == out:
            return out
        out = safe


def literal(x: float, precision: str) -> str:
    """The shortest C literal of ``x`` that reads back to the same ``double`` (or ``float``, suffix ``f``)."""
    if precision == "float":
        s = str(np.float32(x))  # shortest string that reads back to the same float
        if "e" not in s and "." not in s:
            s += ".0"
        return s + "f"
    s = repr(float(x))  # shortest string that reads back to the same double
    if "e" not in s and "." not in s and "inf" not in s and "nan" not in s:
        s += ".0"
    return s


def initializer(a: NDArray, precision: str, indent: int = 0) -> str:
    """A braced C initializer of ``a``, one innermost row per line."""
    if a.ndim == 1:
        return "{" + ", ".join(literal(v, precision) for v in a) + "}"
    pad = "    " * indent
    inner = [initializer(sub, precision, indent + 1) for sub in a]
    return "{\n" + ",\n".join(pad + "    " + r for r in inner) + "\n" + pad + "}"


def sampling_defines(tables: ControllerTables, name: str, P: str) -> str:
    """The header's sample time, or for aperiodic instants the table the target must sample at."""
    if tables.equidistant:
        return f"#define {P}_SAMPLE_TIME {literal(tables.sample_time, 'double')}  /* s */"
    return (f"#define {P}_APERIODIC 1  /* the target must sample at t_k = {name}_sample_instants[k], not k T */\n"
            f"extern const double {name}_sample_instants[{P}_N_SAMPLES + 1];  /* t_0 .. t_N, s */")


def sampling_table(tables: ControllerTables, name: str) -> list[str]:
    """The .c definition of the aperiodic instants (none for equidistant ones)."""
    if tables.equidistant:
        return []
    return [f"/* the sampling instants t_k, s: sample y_k (and write u_k) at these, not at k T */\n"
            f"const double {name}_sample_instants[{tables.N + 1}] = "
            f"{initializer(np.asarray(tables.t_samples), 'double')};\n"]


def sampling_comment(tables: ControllerTables, name: str) -> list[str]:
    """The law box's line on aperiodic instants (none for equidistant ones)."""
    if tables.equidistant:
        return []
    T = tables.sample_intervals
    return ["", f"Aperiodic sampling: sample k is taken at t_k = {name}_sample_instants[k] (intervals "
                f"{float(T.min()):.6g} to {float(T.max()):.6g} s);",
            "the gains hold only at exactly those instants."]


def header_opening(tables: ControllerTables, name: str, precision: str, law: str, work: str) -> str:
    """The opening of ``NAME.h`` that every law shares, up to its sampling defines.

    The comment (the design it came from, the ``law`` in a box, the on-line ``work`` per sample,
    the tables' size, the signals' names and units), the include guard, ``extern "C"`` and the
    dimension and sampling defines.
    """
    P = name.upper()
    names = tables.names
    origin = comment_text(tables.source.name)  # a file name may hold anything but / and NUL

    def io_doc(kind: str) -> str:
        nm, un = names.get(f"{kind}_names"), names.get(f"{kind}_units")
        if not nm:
            return ""
        return comment_text(", ".join(f"{a} [{b}]" if b else a for a, b in zip(nm, un or [""] * len(nm))))

    return f"""\
/*
 * {name}.h -- digital LQG compensator exported by dlqg {__version__}
 * from {origin} (sha256 {tables.sha256[:16]}..., method {comment_text(tables.method or "?")})
 *
{box(law)}
 *
 * On-line work per sample (input + update): {work}.
 * Tables: {tables.table_bytes(precision)} bytes of static const {precision} ({tables.N} samples).
 * States:  {io_doc("state") or tables.n}
 * Inputs:  {io_doc("input") or tables.m}
 * Outputs: {io_doc("output") or tables.p}
 *
 * Freestanding C99: no allocation, no stdio, no libm.
 * Every function returns {P}_OK (0) or a negative code below and changes nothing on an error.
 */
#ifndef {P}_H_INCLUDED
#define {P}_H_INCLUDED

#ifdef __cplusplus
extern "C" {{
#endif

#define {P}_N_STATES {tables.n}
#define {P}_N_INPUTS {tables.m}
#define {P}_N_OUTPUTS {tables.p}
#define {P}_N_SAMPLES {tables.N}
{sampling_defines(tables, name, P)}"""


def code_defines(P: str, codes) -> str:
    """``#define P_<code> <value>  /* what it means */`` of each ``(suffix, value, doc)`` in ``codes``."""
    return "\n".join(f"#define {P}_{suffix} ({value})  /* {doc} */" if value < 0 else
                     f"#define {P}_{suffix} {value}  /* {doc} */" for suffix, value, doc in codes)


def box(text: str) -> str:
    """``text`` as lines of a C block comment (`` * `` before each)."""
    return "\n".join((" * " + line).rstrip() for line in text.splitlines())
