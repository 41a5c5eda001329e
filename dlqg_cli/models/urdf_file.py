"""Reading a URDF file for :mod:`~dlqg_cli.models.urdf`, and refusing what dlqg cannot model.

:func:`read_urdf` parses the XML (the standard library's parser: a ConfigError names the file
and the fault, never a traceback), refuses floating, planar and mimic joints, bad axes and
inertias that are not positive definite, applies ``link_masses`` and returns the text Pinocchio
reads. :func:`stderr_captured` keeps the C++ URDF parser's own complaints off the terminal so
that they can be said in one line.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import ConfigError

__all__ = ["read_urdf", "stderr_captured"]

_MOVABLE = ("revolute", "continuous", "prismatic")


def read_urdf(path: Path, shown: str, link_masses: Mapping[str, float] | None) -> tuple[str, ET.Element, str]:
    """The URDF text (link masses overridden), its root and the sha256 of the file's bytes;
    ConfigErrors for what dlqg cannot model."""
    key = "model.urdf"
    try:
        raw = path.read_bytes()
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"no such file: {shown} (looked for {path})", key=key) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {shown}: {getattr(exc, 'strerror', None) or exc}", key=key) from None
    try:
        root = ET.fromstring(raw)  # bytes: the file may declare its encoding
    except ET.ParseError as exc:
        raise ConfigError(f"{shown} is not well-formed XML: {exc}", key=key) from None
    if root.tag != "robot":
        raise ConfigError(f"{shown} is not a URDF: its root element is <{root.tag}>, expected <robot>", key=key)
    links = {ln.get("name"): ln for ln in root.findall("link")}
    if not links:
        raise ConfigError(f"{shown} has no <link>", key=key)
    for joint in root.findall("joint"):
        name, kind = joint.get("name"), joint.get("type")
        if kind in ("floating", "planar"):
            raise ConfigError(f"{shown}: joint {name!r} is {kind}: dlqg designs for fixed-base manipulators "
                              f"(revolute, continuous, prismatic and fixed joints)", key=key)
        if kind not in (*_MOVABLE, "fixed"):
            raise ConfigError(f"{shown}: joint {name!r} has type {kind!r}: expected revolute, continuous, "
                              f"prismatic or fixed", key=key)
        axis = joint.find("axis")
        if kind in _MOVABLE and axis is not None:
            try:
                a = np.array([float(v) for v in axis.get("xyz", "1 0 0").split()])
            except ValueError:
                a = np.zeros(0)
            if a.shape != (3,) or not np.isfinite(a).all() or not np.linalg.norm(a) > 0:
                raise ConfigError(f"{shown}: joint {name!r} has axis xyz={axis.get('xyz')!r}: expected three "
                                  f"numbers, not all zero", key=key)
        if joint.find("mimic") is not None:
            raise ConfigError(f"{shown}: joint {name!r} mimics another joint: mimic joints are not supported "
                              f"(model the coupling as one joint)", key=key)
    for name, link in links.items():
        inertial = link.find("inertial")
        if inertial is None:
            continue
        _check_inertial(shown, name, inertial)
    if link_masses:
        for name, mass in link_masses.items():
            link = links.get(name)
            if link is None or link.find("inertial") is None:
                massive = sorted(k for k, v in links.items() if v.find("inertial") is not None)
                raise ConfigError(f"{shown} has no link {name!r} with an <inertial>; the links with one are "
                                  f"{', '.join(massive)}", key=f"model.link_masses.{name}")
            inertial = link.find("inertial")
            m_el, i_el = inertial.find("mass"), inertial.find("inertia")
            old = float(m_el.get("value"))
            scale = mass / old if old > 0 else math.nan
            if not math.isfinite(scale):
                raise ConfigError(f"link {name!r} is massless in {shown}: its mass cannot be scaled",
                                  key=f"model.link_masses.{name}")
            m_el.set("value", repr(mass))
            if i_el is not None:  # the same shape, heavier: the inertia scales with the mass
                for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                    i_el.set(a, repr(float(i_el.get(a, "0")) * scale))
        text = ET.tostring(root, encoding="unicode")
    return text, root, hashlib.sha256(raw).hexdigest()


def _check_inertial(shown: str, link: str, inertial: ET.Element) -> None:
    key = "model.urdf"
    try:
        m_el = inertial.find("mass")
        mass = float(m_el.get("value")) if m_el is not None else 0.0
        i_el = inertial.find("inertia")
        vals = {a: float(i_el.get(a, "0")) if i_el is not None else 0.0
                for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    except (TypeError, ValueError):
        raise ConfigError(f"{shown}: link {link!r} has an <inertial> whose mass or inertia is not a number",
                          key=key) from None
    I = np.array([[vals["ixx"], vals["ixy"], vals["ixz"]],
                  [vals["ixy"], vals["iyy"], vals["iyz"]],
                  [vals["ixz"], vals["iyz"], vals["izz"]]])
    if not (math.isfinite(mass) and np.isfinite(I).all()):
        raise ConfigError(f"{shown}: link {link!r} has a non-finite mass or inertia", key=key)
    if mass < 0:
        raise ConfigError(f"{shown}: link {link!r} has a negative mass {mass}", key=key)
    if mass == 0 and not (I == 0).all():
        raise ConfigError(f"{shown}: link {link!r} has no mass but a rotational inertia", key=key)
    if mass > 0:
        eig = np.linalg.eigvalsh(I)
        if not eig[0] > 0:
            raise ConfigError(f"{shown}: link {link!r} has an inertia that is not positive definite "
                              f"(eigenvalues {', '.join(f'{e:.4g}' for e in eig)} kg m^2)", key=key)


@contextlib.contextmanager
def stderr_captured():
    """Collect what C++ code writes to file descriptor 2 (the URDF parser's errors) instead of showing it.

    Yields a list that holds the captured text, stripped, once the block has ended.
    """
    said: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2: nothing to hide
        yield said
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace").strip()
            if text:
                said.append(" ".join(text.split()))
