"""Plugin code a run calls (its lifecycle hooks, its loggers) cannot fake success: a plugin that raises, exits
or interrupts itself is named, and the run stops with one message (exit 1); a Ctrl-C the user presses still
stops the run after the step."""

from __future__ import annotations

import signal
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import pytest
from pydantic import BaseModel, ConfigDict
from typer.testing import CliRunner

from letsmap import cli
from letsmap.engine.loggers import RunLogger
from letsmap.engine.runner import run_recipe, stop_on_sigint
from letsmap.hookspecs import hookimpl
from letsmap.plugin_manager import PluginLoadWarning, PluginRunError, load_plugins, plugin_code
from letsmap.slots import PluginSpec
from tests.engine import toy_engine
from tests.engine.engine_fixtures import toy_recipe
from tests.reliability.test_bad_inputs import TINY, install, plugin_state  # noqa: F401 - plugin_state: a fixture

FAILURES: dict[str, BaseException] = {
    "raises": RuntimeError("the plugin's bug"),
    "exits-0": SystemExit(0),
    "interrupts": KeyboardInterrupt(),
}


@dataclass(frozen=True)
class Case:
    """Plugin code (a hook, or a logger method) failing in one way; ``names`` must be in the message."""

    id: str
    hook: str | None  # a lifecycle hook, or None for the failing logger
    method: str  # the logger's method that fails (with hook None)
    failure: str
    names: str


HOOK_CASES = [
    Case(f"{hook}-{failure}", hook, "", failure, f"plugin 'failing_hook' failed in hook {hook}")
    for hook in ("letsmap_run_start", "letsmap_stage_end", "letsmap_evaluated")
    for failure in FAILURES
]
LOGGER_CASES = [
    Case(f"logger-{method}-{failure}", None, method, failure, f"'failing_hook' failed in logger 'failing': {method}")
    for method in ("builder", "record", "picture", "close")
    for failure in FAILURES
]


class FailingLoggerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["failing"] = "failing"
    method: str = "record"
    failure: str = "raises"


class FailingLogger(RunLogger):
    def __init__(self, config: FailingLoggerConfig, root: Path) -> None:
        self.config = config
        self._fail_in("builder")

    def _fail_in(self, method: str) -> None:
        if self.config.method == method:
            raise FAILURES[self.config.failure]

    def record(self, record: Mapping[str, Any]) -> None:
        self._fail_in("record")

    def picture(self, stage: str, step: int, name: str, rgb: Any) -> None:
        self._fail_in("picture")

    def close(self) -> None:
        self._fail_in("close")


def plugin(case: Case) -> ModuleType:
    """A plugin module registered in-process: one failing lifecycle hook, and the failing logger kind."""

    def fail() -> None:
        raise FAILURES[case.failure]

    def loggers() -> list[PluginSpec]:
        factory = lambda config: lambda root: FailingLogger(config, root)  # noqa: E731
        return [PluginSpec(kind="failing", config=FailingLoggerConfig, factory=factory)]

    hooks = {"letsmap_loggers": hookimpl(loggers)}
    if case.hook is not None:
        fail.__name__ = case.hook
        hooks[case.hook] = hookimpl(fail)
    module = ModuleType("failing_hook")
    vars(module).update(hooks)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("case", HOOK_CASES + LOGGER_CASES, ids=[c.id for c in HOOK_CASES + LOGGER_CASES])
def test_failing_plugin_code_stops_the_run_naming_the_plugin(case: Case, tmp_path: Path) -> None:
    plugins = load_plugins(autoload=False, extra_modules=[toy_engine, plugin(case)])
    overrides = ["stages.0.steps=1", "stages.1.epochs=1", "stages.0.eval_every=1"]
    if case.hook is None:
        logger = f'{{kind = "failing", method = "{case.method}", failure = "{case.failure}"}}'
        overrides.append(f"runtime.loggers=[{logger}]")
    recipe = toy_recipe(plugins, *overrides)
    with pytest.raises(PluginRunError) as info:
        run_recipe(recipe, plugins, tmp_path / "run", builders=toy_engine.TOY_BUILDERS, show_progress=False)
    message = str(info.value)
    assert case.names in message and type(FAILURES[case.failure]).__name__ in message, message
    assert "stopped: " in message


def test_a_ctrl_c_during_plugin_code_goes_to_the_run_and_the_plugins_own_interrupt_does_not() -> None:
    stop = threading.Event()
    with stop_on_sigint(stop):
        with plugin_code("p", "hook h", "remedy"):
            signal.raise_signal(signal.SIGINT)  # the first Ctrl-C: the run stops after this step
        assert stop.is_set()
        with pytest.raises(KeyboardInterrupt), plugin_code("p", "hook h", "remedy"):
            signal.raise_signal(signal.SIGINT)  # the second: abort at once, as without plugin code
        own = pytest.raises(PluginRunError, match="plugin 'p' failed in hook h \\(KeyboardInterrupt\\)")
        with own, plugin_code("p", "hook h", "remedy"):
            raise KeyboardInterrupt


def install_exiting_hook(site: Path, monkeypatch: pytest.MonkeyPatch, module: str, hook: str) -> None:
    """A distribution ``module`` on the path whose hook ``hook`` (its signature) calls ``sys.exit(0)``."""
    install(site, {module: f"import sys\nfrom letsmap.api import hookimpl\n@hookimpl\ndef {hook}:\n    sys.exit(0)\n"})
    monkeypatch.syspath_prepend(str(site))


@pytest.mark.slow
def test_a_run_start_hook_calling_sys_exit_0_exits_1_naming_its_distribution(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    plugin_state: None,  # noqa: F811
) -> None:
    install_exiting_hook(tmp_path / "site", monkeypatch, "quits", "letsmap_run_start()")
    out = tmp_path / "run"
    args = ["recipe", "run", str(TINY), f'--set=data.cache="{tmp_path / "cache"}"', "--out", str(out)]
    result = CliRunner().invoke(cli.app, args)
    assert result.exit_code == 1, result.output
    assert "plugin 'quits:quits' failed in hook letsmap_run_start (SystemExit: 0)" in result.output
    assert "letsmap --disable quits:quits" in result.output and "Traceback" not in result.output
    assert not (out / "checkpoints").exists()


def test_a_cli_hook_calling_sys_exit_loses_its_commands_not_the_command_line(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    plugin_state: None,  # noqa: F811
) -> None:
    install_exiting_hook(tmp_path / "site", monkeypatch, "quits_cli", "letsmap_cli(app)")
    with pytest.warns(PluginLoadWarning, match="'quits-cli:quits_cli' skipped: hook letsmap_cli: SystemExit: 0"):
        result = CliRunner().invoke(cli.app, ["recipe", "validate", str(TINY)])
    assert result.exit_code == 0, result.output
    assert "ok" in result.output
