"""Controller tuning: casadi/IPOPT choose the trajectory controller's saturations (``imavctl tune``).

Public API (imported lazily, so ``import imavctl.tuning`` does not load casadi):
``build_spec``, ``tune``, ``predict``, ``compare_with_simulation``, ``write_profile``, ``TuneResult``,
``TuneSpec``.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "TuneResult",
    "TuneSpec",
    "build_spec",
    "compare_with_simulation",
    "predict",
    "tune",
    "write_profile",
]


def __getattr__(name: str) -> Any:
    if name in __all__:
        import importlib

        return getattr(importlib.import_module("imavctl.tuning.api"), name)
    raise AttributeError(f"module 'imavctl.tuning' has no attribute {name!r}")
