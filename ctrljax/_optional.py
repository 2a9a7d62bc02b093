"""Dependencies of one feature, declared as a pip extra in pyproject.toml."""

from __future__ import annotations

import importlib

from .params import ParameterError


def require(module: str, extra: str, feature: str):
    """Import ``module`` or raise a one-line :class:`ParameterError` naming the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ParameterError(
            f"{feature} needs the package {module!r}, which is not installed; pip install 'ctrljax[{extra}]'"
        ) from None
