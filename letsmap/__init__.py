"""LetsMap: unsupervised representation learning for label-efficient semantic BEV mapping.

The core package knows slots and contracts only; concrete backbones, adapters, density fields,
lifting strategies, pretext tasks, heads and datasets are plugins registered through the
``letsmap`` entry-point group (the built-ins in ``plugins/`` included).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("letsmap")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
