"""The one place where the CLI turns an expected error into a message and exit code 1.

Expected: a ``LetsMapError`` (recipe, run folder, checkpoint, data, registry), a pydantic
``ValidationError``, a file error (``OSError``, undecodable text) or a ``ValueError`` a part raised
for input it refuses. Each prints one message on stderr; ``letsmap --debug ...`` re-raises it
with its traceback. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from typing import Any

import typer
from pydantic import ValidationError
from typer.core import TyperGroup

from letsmap.errors import LetsMapError

EXPECTED_ERRORS: tuple[type[BaseException], ...] = (LetsMapError, ValidationError, OSError, UnicodeError, ValueError)
EXIT_PROBLEM = 1


def error_message(error: BaseException) -> str:
    """One message: what went wrong (the error names the file or field) and how to see more."""
    text = str(error).strip() or type(error).__name__
    if isinstance(error, ValidationError):  # one line per field, without pydantic's links
        fields = (f"{'.'.join(map(str, e['loc']))}: {e['msg']} (got {e.get('input')!r})" for e in error.errors())
        text = f"{error.title}: " + "; ".join(fields)
    return f"error: {text}\n(run 'letsmap --debug ...' to see the traceback)"


class ErrorReportingGroup(TyperGroup):
    """The root command group: every subcommand runs inside ``invoke``, so one handler covers all."""

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except EXPECTED_ERRORS as error:
            if ctx.params.get("debug"):
                raise
            typer.echo(error_message(error), err=True)
            raise typer.Exit(EXIT_PROBLEM) from None
