"""Hypothesis settings profiles of the test suite: ``ci`` (every example) and ``dev`` (a few).

``ci`` runs each property test with the example count it names (``examples(200)`` is 200);
``dev``, for the edit-and-test loop, runs a tenth of it (at least 5). The profile is chosen by
``HYPOTHESIS_PROFILE`` (``ci`` or ``dev``); without it, ``ci`` where ``CI`` is set to a true
value (as CI services do) and ``dev`` elsewhere. ``pytest --hypothesis-profile=NAME`` overrides
both. ``conftest.py`` registers and loads the profile before any test module is imported, so
:func:`examples` sees it when the decorators run.
"""

from __future__ import annotations

import os
from typing import Mapping

from hypothesis import settings

settings.register_profile("ci", deadline=None, print_blob=True)
settings.register_profile("dev", max_examples=10, deadline=None)


def chosen_profile(environ: Mapping[str, str] = os.environ) -> str:
    """The profile ``environ`` selects: ``HYPOTHESIS_PROFILE``, else ``ci`` under a true ``CI``, else ``dev``."""
    name = environ.get("HYPOTHESIS_PROFILE", "").strip()
    if name:
        return name
    return "ci" if environ.get("CI", "").strip().lower() in ("1", "true", "yes") else "dev"


def examples(ci: int) -> int:
    """The example count of a property test that runs ``ci`` examples under the ``ci`` profile."""
    return ci if settings.get_current_profile_name() != "dev" else max(5, ci // 10)
