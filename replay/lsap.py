"""scipy's ``linear_sum_assignment`` without importing the rest of ``scipy.optimize``.

``from scipy.optimize import linear_sum_assignment`` executes all of ``scipy.optimize`` (and
``scipy.linalg``, ``scipy.sparse`` … behind it: 444 modules, about 22 MiB of heap): about 0.3 s
of a ``metrics track`` run on these machines, for one function that lives in its own C
extension, ``scipy/optimize/_lsap``. This module loads that extension file directly
(registered under its own name, so a later ``import scipy.optimize`` reuses it) and falls back
to the ordinary import where the file is not where scipy 1.9+ puts it. The function is scipy's
own, so every assignment (ties included) is the one TrackEval gets. It lives in ``replay/`` so
that the trackers and box matching in ``fusion/`` and the metrics in ``metrics/`` share it.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["linear_sum_assignment"]

_NAME = "scipy.optimize._lsap"

Assignment = Callable[..., Any]
"""``(cost, maximize=False) -> (rows, cols)`` intp arrays, as scipy's (untyped there too)."""


def _load() -> Assignment:
    module: Any = sys.modules.get(_NAME)
    if module is None:
        scipy_spec = importlib.util.find_spec("scipy")
        folders = list(scipy_spec.submodule_search_locations or []) if scipy_spec else []
        for folder in folders:
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = Path(folder) / "optimize" / f"_lsap{suffix}"
                if not path.is_file():
                    continue
                spec = importlib.util.spec_from_file_location(_NAME, path)
                if spec is None or spec.loader is None:
                    continue
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
                sys.modules[_NAME] = module
                break
            if module is not None:
                break
    func: Assignment | None = getattr(module, "linear_sum_assignment", None)
    if func is None:
        from scipy.optimize import linear_sum_assignment

        func = linear_sum_assignment
    return func


linear_sum_assignment: Assignment = _load()
