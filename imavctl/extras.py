"""Optional dependencies (pyproject's extras): import one or say which extra to install.

The core (validate, sim, run, report, log) needs none of them; ``imavctl tune`` needs
``[tune]`` (casadi), the real-drone drivers ``[real]``, Dask sweeps ``[cluster]``, live Foxglove
``[live]``. A missing one is a UsageError naming the pip command, never a traceback.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from imavctl.errors import UsageError


class MissingExtraError(UsageError):
    """An optional dependency is not installed (exit 2, like other usage errors)."""


def require(module: str, extra: str, feature: str) -> ModuleType:
    """Import ``module``, or raise MissingExtraError naming ``pip install 'imavctl[extra]'``.

    Parameters
    ----------
    module
        The module to import (``"casadi"``).
    extra
        The extra of pyproject.toml that installs it (``"tune"``).
    feature
        What needs it, for the message (``"imavctl tune"``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{feature} needs the Python package {module!r}, which is not installed ({exc})",
            hint=f"pip install 'imavctl[{extra}]'",
        ) from None
