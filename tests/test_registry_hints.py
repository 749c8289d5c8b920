"""A plugin that cannot be loaded as written says which plugin, which hook and what to do;
an unknown plugin says when NOVELMAP_DISABLE_PLUGIN_AUTOLOAD hid it (docs/plugins.md)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from pydantic import BaseModel, ConfigDict
from test_registry import _EntryPoint, _fake_entry_points, _plugin

from novelmap import registry
from novelmap.errors import UserError


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid")


def test_a_misspelt_hook_names_the_plugin_the_hook_and_the_likely_one(monkeypatch):
    bad = _plugin(novelmap_register_planner=lambda register: None)
    _fake_entry_points(monkeypatch, [_EntryPoint("typo", bad, "novelmap-typo")])
    with pytest.raises(UserError) as err:
        registry.make_plugin_manager(autoload=True)
    assert err.value.lines == (
        "plugin 'typo' from distribution 'novelmap-typo' implements an unknown hook "
        "'novelmap_register_planner' (did you mean 'novelmap_register_planners'?) "
        "(hooks are listed in novelmap.hookspecs; set NOVELMAP_DISABLE_PLUGIN_AUTOLOAD=1 "
        "to load only the built-ins)",
    )


def test_a_hook_with_a_wrong_argument_is_one_line_not_a_traceback(monkeypatch):
    bad = _plugin(novelmap_register_planners=lambda registr: None)
    _fake_entry_points(monkeypatch, [_EntryPoint("args", bad, "novelmap-args")])
    with pytest.raises(UserError) as err:
        registry.make_plugin_manager(autoload=True)
    [line] = err.value.lines
    assert line.startswith("plugin 'args' from distribution 'novelmap-args': ")
    assert "registr" in line and "novelmap.hookspecs" in line


def test_an_unknown_plugin_says_that_autoload_is_off(monkeypatch):
    own = _plugin(novelmap_register_planners=lambda register: register("own", dict, Params))
    other = _plugin(novelmap_register_planners=lambda register: register("other", dict, Params))
    eps = [_EntryPoint("own", own, "novelmap"), _EntryPoint("other", other, "novelmap-other")]
    _fake_entry_points(monkeypatch, eps)
    monkeypatch.setenv(registry.DISABLE_AUTOLOAD_ENV, "1")
    reg = registry.Registry(*registry.make_plugin_manager())
    with pytest.raises(UserError) as err:
        reg.get("planner", "other", where="planner.name")
    assert err.value.lines == (
        "planner.name: unknown planner plugin 'other' (registered: own); "
        "NOVELMAP_DISABLE_PLUGIN_AUTOLOAD is set, so only novelmap's built-ins are loaded and "
        "1 installed plugin distributions (novelmap-other) are not: unset it to use them",
    )
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV)
    reg = registry.Registry(*registry.make_plugin_manager())
    with pytest.raises(UserError) as err:
        reg.get("planner", "nosuch", where="planner.name")
    assert "NOVELMAP_DISABLE" not in err.value.lines[0]


def test_the_cli_prints_the_misspelt_hook_in_one_line_with_exit_code_2(tmp_path):
    """The real entry-point path: a distribution on PYTHONPATH with a misspelt hook."""
    pkg = tmp_path / "typo_plugin.py"
    pkg.write_text(
        textwrap.dedent(
            """
            from novelmap.api import hookimpl

            @hookimpl
            def novelmap_register_planner(register):
                pass
            """
        )
    )
    info = tmp_path / "typo_plugin-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: typo-plugin\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[novelmap]\ntypo = typo_plugin\n")
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-m", "novelmap", "plugins"], capture_output=True, text=True, env=env
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == [
        "novelmap: error: plugin 'typo' from distribution 'typo-plugin' implements an unknown "
        "hook 'novelmap_register_planner' (did you mean 'novelmap_register_planners'?) "
        "(hooks are listed in novelmap.hookspecs; set NOVELMAP_DISABLE_PLUGIN_AUTOLOAD=1 to "
        "load only the built-ins)"
    ]
