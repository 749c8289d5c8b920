"""``parametrize_with_checks``: one pytest test per (plugin, check), as in scikit-learn."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from novelmap.testing._base import PluginUnderTest, as_plugin, infer_kind
from novelmap.testing.api import checks_for


def plugin_checks(plugins: Iterable[Any]) -> list[tuple[PluginUnderTest, Any]]:
    """Every ``(plugin, check)`` pair for ``plugins``, skipped checks included."""
    pairs = []
    for subject in plugins:
        plugin = as_plugin(infer_kind(subject), subject)
        pairs.extend((plugin, check) for check in checks_for(plugin.kind))
    return pairs


def parametrize_with_checks(plugins: Iterable[Any]) -> Any:
    """A ``pytest.mark.parametrize("plugin, check", ...)`` over every check of every plugin.

    ``plugins`` holds ``PluginUnderTest`` values (see ``registered_plugins``),
    registry ``PluginSpec`` values or subclasses of the interfaces; each
    pair is its own test, with the id ``<kind>:<name>-<check>``, and a check
    in the plugin's ``skip`` is marked skipped with its reason. Use::

        @parametrize_with_checks(registered_plugins("planner"))
        def test_planner_conforms(plugin, check):
            check(plugin)
    """
    import pytest  # only the test helpers need pytest

    params = []
    for plugin, check in plugin_checks(plugins):
        reason = plugin.skip.get(check.name)
        marks = [pytest.mark.skip(reason=reason)] if reason else []
        params.append(pytest.param(plugin, check, id=f"{plugin}-{check.name}", marks=marks))
    return pytest.mark.parametrize("plugin, check", params)
