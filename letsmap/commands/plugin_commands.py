"""Commands that plugins add through the ``letsmap_cli`` hook, joined to the command line when it first looks
a command up: by then the root options (``--no-plugins``, ``--disable``) are parsed, so they decide which
plugins load, and a plugin's commands show in ``letsmap --help`` like the built-in ones."""

from __future__ import annotations

import warnings

import typer
from typer.core import TyperCommand, TyperGroup

from letsmap.commands.context import plugins_loaded, set_autoload
from letsmap.commands.error_report import ErrorReportingGroup
from letsmap.plugin_manager import PluginLoadWarning, hook_calls


class PluginCommandsGroup(ErrorReportingGroup):
    """The root group: built-in commands plus every plugin's ``letsmap_cli`` commands."""

    plugin_commands_joined = False

    def list_commands(self, ctx: typer.Context) -> list[str]:
        self._join_plugin_commands(ctx)
        return super().list_commands(ctx)

    def get_command(self, ctx: typer.Context, cmd_name: str) -> TyperCommand | TyperGroup | None:
        self._join_plugin_commands(ctx)
        return super().get_command(ctx, cmd_name)

    def _join_plugin_commands(self, ctx: typer.Context) -> None:
        if self.plugin_commands_joined:
            return
        self.plugin_commands_joined = True
        params = ctx.find_root().params
        set_autoload(False if params.get("no_plugins") else None, tuple(params.get("disable") or ()))
        for plugin, call in hook_calls(plugins_loaded().manager, "letsmap_cli"):
            app = typer.Typer()
            try:
                call(app=app)
                added = app.registered_commands or app.registered_groups
                commands = typer.main.get_group(app).commands if added else {}
            except (Exception, SystemExit) as error:  # a broken plugin loses its commands, not the command line
                _warn(plugin, f"hook letsmap_cli: {type(error).__name__}: {error}")
                continue
            for name, command in commands.items():
                join_command(self, name, command, plugin)


def join_command(group: TyperGroup, name: str, command: TyperCommand | TyperGroup, plugin: str) -> None:
    """Add ``command`` to ``group``; a group joins the same-named group's commands; a taken name warns."""
    existing = group.commands.get(name)
    if existing is None:
        group.add_command(command, name)
    elif isinstance(existing, TyperGroup) and isinstance(command, TyperGroup):
        for sub_name, sub_command in command.commands.items():
            join_command(existing, sub_name, sub_command, plugin)
    else:
        _warn(plugin, f"hook letsmap_cli: command '{name}' exists already; this one is not added")


def _warn(plugin: str, why: str) -> None:
    warnings.warn(f"letsmap plugin '{plugin}' skipped: {why}", PluginLoadWarning, stacklevel=2)
