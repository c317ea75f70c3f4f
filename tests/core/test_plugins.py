"""The plugin manager: entry points, broken plugins, autoload switch, --disable, a real third-party install."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from letsmap.plugin_manager import DISABLE_AUTOLOAD_ENV, PluginLoadWarning, load_plugins
from letsmap.recipe import RecipeError, load_recipe
from letsmap.registry import RegistryError
from tests.core import toy_plugins

EXAMPLE_PACKAGE = Path(__file__).resolve().parents[2] / "examples" / "letsmap-example-head"


def write_distribution(site: Path, name: str, entry_points: dict[str, str], modules: dict[str, str]) -> None:
    """Lay out an installed distribution (dist-info + modules) by hand, as pip would."""
    info = site / f"{name.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[letsmap]\n{lines}\n")
    for module, source in modules.items():
        (site / f"{module}.py").write_text(source)


def test_extra_module_kinds_are_registered_with_their_provider() -> None:
    loaded = load_plugins(autoload=False, extra_modules=[toy_plugins])
    entry = loaded.registry.get("backbone", "toy_backbone")
    assert entry.provider == "tests.core.toy_plugins"


def test_broken_entry_point_warns_naming_distribution_and_error(tmp_path: Path, monkeypatch) -> None:
    write_distribution(tmp_path, "broken-plugin", {"oops": "module_that_does_not_exist"}, {})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="broken-plugin:oops.*ModuleNotFoundError"):
        loaded = load_plugins(autoload=True)
    assert any("broken-plugin" in s for s in loaded.skipped)


def test_autoload_off_skips_third_party_entry_points(tmp_path: Path, monkeypatch) -> None:
    write_distribution(tmp_path, "broken-plugin", {"oops": "module_that_does_not_exist"}, {})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv(DISABLE_AUTOLOAD_ENV, "1")
    loaded = load_plugins()
    assert loaded.skipped == ()


def test_duplicate_kind_across_distributions_names_both(tmp_path: Path, monkeypatch) -> None:
    source = Path(toy_plugins.__file__).read_text()
    write_distribution(tmp_path, "dup-one", {"a": "dup_one"}, {"dup_one": source})
    write_distribution(tmp_path, "dup-two", {"b": "dup_two"}, {"dup_two": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="provided twice: by 'dup-(one|two)' and by 'dup-(one|two)'"):
        loaded = load_plugins(autoload=True)
    with pytest.raises(RegistryError, match="backbone kind 'toy_backbone' is provided twice: by 'dup-"):
        loaded.registry.get("backbone", "toy_backbone")
    assert loaded.registry.get("backbone", "resnet").provider == "letsmap"  # every other kind still works


def test_hook_that_raises_is_skipped_with_a_warning(tmp_path: Path, monkeypatch) -> None:
    source = (
        "from letsmap.hookspecs import hookimpl\n"
        "@hookimpl\n"
        "def letsmap_heads():\n"
        "    raise RuntimeError('no weights here')\n"
    )
    write_distribution(tmp_path, "raising-plugin", {"r": "raising_plugin"}, {"raising_plugin": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="raising-plugin.*letsmap_heads: RuntimeError: no weights"):
        load_plugins(autoload=True)


def test_malformed_spec_is_skipped_with_a_warning(tmp_path: Path, monkeypatch) -> None:
    source = (
        "from letsmap.hookspecs import hookimpl\n"
        "from letsmap.slots import PluginSpec\n"
        "from pydantic import BaseModel\n"
        "class NoKind(BaseModel):\n"
        "    width: int = 1\n"
        "@hookimpl\n"
        "def letsmap_heads():\n"
        "    return [PluginSpec(kind='odd', config=NoKind, factory=dict)]\n"
    )
    write_distribution(tmp_path, "malformed-plugin", {"m": "malformed_plugin"}, {"malformed_plugin": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="malformed-plugin.*letsmap_heads: RegistryError: .*has no 'kind' field"):
        loaded = load_plugins(autoload=True)
    assert "odd" not in loaded.registry.kinds("head")
    assert "bev" in loaded.registry.kinds("head")  # the built-ins still load


def _run_cli(site: Path, *args: str, env_extra: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    env.update(env_extra or {})
    return subprocess.run(
        [sys.executable, "-m", "letsmap.cli", *args], capture_output=True, text=True, env=env, timeout=120
    )


@pytest.fixture(scope="module")
def installed_example(tmp_path_factory) -> Path:
    """pip-install the example third-party package into a separate folder for real."""
    site = tmp_path_factory.mktemp("site")
    result = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(site), str(EXAMPLE_PACKAGE)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert any(site.glob("letsmap_example_head-*.dist-info/entry_points.txt"))
    return site


@pytest.mark.slow
def test_installed_example_package_shows_in_plugins(installed_example: Path) -> None:
    result = _run_cli(installed_example, "plugins")
    assert result.returncode == 0, result.stderr
    row = next(line for line in result.stdout.splitlines() if "mlp_bev" in line)
    assert "letsmap-example-head" in row and "head" in row


@pytest.mark.slow
def test_recipe_with_the_example_kind_validates_and_builds(installed_example: Path, tmp_path: Path) -> None:
    """The third-party head in the engine's tiny real recipe: it validates, builds and predicts BEV logits."""
    tiny = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"
    recipe = tmp_path / "third_party.toml"
    cache = tmp_path / "cache"
    recipe.write_text(
        f'extends = "{tiny}"\n[data]\ncache = "{cache}"\n[model.heads.bev]\nkind = "mlp_bev"\nhidden = 16\n'
    )
    assert _run_cli(installed_example, "recipe", "validate", str(recipe)).returncode == 0
    script = (
        "import sys, torch\n"
        "from letsmap.plugin_manager import load_plugins\n"
        "from letsmap.recipe import load_recipe\n"
        "from letsmap.model import build_model\n"
        "from letsmap.data import collate\n"
        "plugins = load_plugins()\n"
        "recipe = load_recipe(sys.argv[1], plugins.registry).recipe\n"
        "model = build_model(recipe.model, plugins.registry)\n"
        "source = plugins.registry.build('dataset', recipe.data)\n"
        "batch = collate([source.window(source.ids('train')[0])])\n"
        "logits = model.predict_bev(batch).logits\n"
        "provider = plugins.registry.get('head', 'mlp_bev').provider\n"
        "print(type(model.heads['bev']).__name__, provider, tuple(logits.shape))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(installed_example), os.environ.get("PYTHONPATH", "")])}
    built = subprocess.run([sys.executable, "-c", script, str(recipe)], capture_output=True, text=True, env=env)
    assert built.returncode == 0, built.stderr
    name, provider, shape = built.stdout.strip().split(" ", 2)
    assert (name, provider) == ("MlpBevHead", "letsmap-example-head")
    assert shape == "(1, 8, 16, 16)"  # 8 classes over the 16 x 16 voxel columns of the tiny grid
    hidden = _run_cli(installed_example, "--no-plugins", "recipe", "validate", str(recipe))
    assert hidden.returncode == 1 and "unknown head kind 'mlp_bev'" in hidden.stderr


@pytest.mark.slow
def test_disable_flag_hides_the_example_package_and_its_commands_go_with_a_builtin(installed_example: Path) -> None:
    result = _run_cli(installed_example, "--disable", "letsmap-example-head", "plugins")
    assert result.returncode == 0, result.stderr
    assert "mlp_bev" not in result.stdout and "bev " in result.stdout
    synth = _run_cli(installed_example, "--disable=datasets-synthetic-commands", "data", "synth", "--help")
    assert synth.returncode == 2 and "No such command 'synth'" in synth.stderr


@pytest.mark.slow
def test_the_example_package_passes_the_conformance_suite(installed_example: Path, tmp_path: Path) -> None:
    """Its own tests (LetsMap's letsmap.testing suite over its kinds) against the installed package, as its CI runs."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(installed_example), os.environ.get("PYTHONPATH", "")])}
    command = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(EXAMPLE_PACKAGE / "tests")]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "3 passed" in result.stdout and "skipped" not in result.stdout


@pytest.mark.slow
def test_no_plugins_flag_hides_the_example_package(installed_example: Path) -> None:
    result = _run_cli(installed_example, "--no-plugins", "plugins")
    assert result.returncode == 0, result.stderr
    assert "mlp_bev" not in result.stdout


@pytest.mark.slow
def test_broken_entry_point_does_not_break_the_cli(tmp_path: Path) -> None:
    write_distribution(tmp_path, "broken-plugin", {"oops": "module_that_does_not_exist"}, {})
    result = _run_cli(tmp_path, "plugins")
    assert result.returncode == 0
    assert "broken-plugin:oops" in result.stderr and "skipped" in result.stderr


@pytest.mark.parametrize(
    ("body", "error"),
    [("import sys\nsys.exit(0)\n", "SystemExit"), ("raise KeyboardInterrupt\n", "KeyboardInterrupt"),
     ("raise SystemExit('plugin quit')\n", "SystemExit: plugin quit")],
)
def test_a_plugin_that_exits_or_interrupts_at_import_is_skipped(tmp_path: Path, monkeypatch, body, error) -> None:
    write_distribution(tmp_path, "exiting-plugin", {"x": "exiting_plugin"}, {"exiting_plugin": body})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match=f"exiting-plugin:x.*{error}"):
        loaded = load_plugins(autoload=True)
    assert "resnet" in loaded.registry.kinds("backbone")


def test_a_hook_raising_system_exit_is_skipped(tmp_path: Path, monkeypatch) -> None:
    source = "from letsmap.hookspecs import hookimpl\n@hookimpl\ndef letsmap_heads():\n    raise SystemExit(3)\n"
    write_distribution(tmp_path, "exit-hook", {"e": "exit_hook"}, {"exit_hook": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="exit-hook.*letsmap_heads: SystemExit"):
        load_plugins(autoload=True)


def test_a_real_ctrl_c_while_loading_still_stops_the_program(tmp_path: Path, monkeypatch) -> None:
    source = "import os, signal, time\nos.kill(os.getpid(), signal.SIGINT)\ntime.sleep(5)\n"
    write_distribution(tmp_path, "slow-plugin", {"s": "slow_plugin"}, {"slow_plugin": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    # Python's own handler, as in a terminal: a program started in the background by a shell ignores SIGINT
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            load_plugins(autoload=True)
    finally:
        signal.signal(signal.SIGINT, previous)


TYPO_PLUGIN = (
    "from letsmap.hookspecs import hookimpl\n"
    "from tests.core.toy_plugins import letsmap_backbones\n"
    "@hookimpl\n"
    "def letsmap_head():\n"
    "    return []\n"
)


def test_a_misspelled_hook_name_warns_with_the_nearest_hook_and_skips_the_plugin(tmp_path: Path, monkeypatch) -> None:
    """pluggy's check_pending finds it; the plugin goes as a whole, like one that fails to import."""
    write_distribution(tmp_path, "typo-plugin", {"t": "typo_plugin"}, {"typo_plugin": TYPO_PLUGIN})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="'typo-plugin:t' skipped: hook 'letsmap_head' is not a LetsMap hook.*"
                      "did you mean 'letsmap_heads'"):  # fmt: skip
        loaded = load_plugins(autoload=True)
    assert "toy_backbone" not in loaded.registry.kinds("backbone")
    assert "resnet" in loaded.registry.kinds("backbone")


def test_an_optional_hook_of_another_version_is_no_misspelling(tmp_path: Path, monkeypatch, recwarn) -> None:
    source = TYPO_PLUGIN.replace("@hookimpl\n", "@hookimpl(optionalhook=True)\n")
    write_distribution(tmp_path, "newer-plugin", {"n": "newer_plugin"}, {"newer_plugin": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    loaded = load_plugins(autoload=True)
    assert loaded.registry.get("backbone", "toy_backbone").provider == "newer-plugin"
    assert not [w for w in recwarn if issubclass(w.category, PluginLoadWarning)]


@pytest.mark.parametrize("name", ["dup-one", "a", "dup-one:a"])
def test_disable_blocks_a_plugin_by_distribution_or_entry_point_name(tmp_path: Path, monkeypatch, name: str) -> None:
    source = Path(toy_plugins.__file__).read_text()
    write_distribution(tmp_path, "dup-one", {"a": "dup_one"}, {"dup_one": source})
    write_distribution(tmp_path, "dup-two", {"b": "dup_two"}, {"dup_two": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    loaded = load_plugins(autoload=True, disabled=[name])  # without it: a conflict (see above)
    assert loaded.registry.get("backbone", "toy_backbone").provider == "dup-two"
    assert loaded.skipped == ()
    assert loaded.manager.is_blocked(name)


def test_disable_blocks_a_builtin_and_names_a_name_that_matches_nothing() -> None:
    with pytest.warns(PluginLoadWarning, match="--disable 'heads-rgbb': no plugin has that entry-point name"):
        loaded = load_plugins(autoload=False, disabled=["heads-rgb", "heads-rgbb"])
    assert "rgb" not in loaded.registry.kinds("head") and "bev" in loaded.registry.kinds("head")


def test_a_kind_shadowing_a_builtin_fails_only_recipes_using_it(tmp_path: Path, monkeypatch) -> None:
    source = (
        "from letsmap.hookspecs import hookimpl\n"
        "from letsmap.builtins.backbones.resnet import ResNetConfig, build_resnet\n"
        "from letsmap.slots import PluginSpec\n"
        "@hookimpl\n"
        "def letsmap_backbones():\n"
        "    return [PluginSpec(kind='resnet', config=ResNetConfig, factory=build_resnet)]\n"
    )
    write_distribution(tmp_path, "shadow-plugin", {"s": "shadow_plugin"}, {"shadow_plugin": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(PluginLoadWarning, match="backbone kind 'resnet' is provided twice"):
        loaded = load_plugins(autoload=True)
    recipe = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"
    with pytest.raises(RecipeError, match="model.backbone.kind: backbone kind 'resnet' is provided twice: by '"):
        load_recipe(recipe, loaded.registry)
    assert "dinov2" in loaded.registry.kinds("backbone")
