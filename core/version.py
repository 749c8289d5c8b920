"""novelmap's version, in a module of its own so that every part of the package can
read it without importing the package's top level (which would close an import cycle)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("novelmap")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0+unknown"

__all__ = ["__version__"]
