"""Optional extras (``pip install 'letsmap[NAME]'``): import one where it is needed, or say how to install it."""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

from letsmap.errors import LetsMapError


class MissingExtraError(LetsMapError, ImportError):
    """A feature needs a package of an optional extra that is not installed; the message says how to install it."""


def install_command(extra: str) -> str:
    return f"pip install 'letsmap[{extra}]'"


def extra_installed(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    return importlib.util.find_spec(module) is not None


def require_extra(module: str, extra: str, purpose: str) -> ModuleType:
    """Import ``module`` of the extra ``extra``; a MissingExtraError names ``purpose`` and the install command."""
    if not extra_installed(module):
        raise MissingExtraError(f"{purpose} needs the '{module}' package: {install_command(extra)}")
    return importlib.import_module(module)
