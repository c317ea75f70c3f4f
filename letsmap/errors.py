"""The base of every error a user can act on (a recipe, a file, a folder, a plugin, an argument).

The CLI prints such an error as one message and exits 1; a plugin may raise it (or a ValueError)
for input it refuses. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class LetsMapError(Exception):
    """A problem with what the user gave: the message says what, where, and what would be right."""
