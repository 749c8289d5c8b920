"""The entry points of the kit: ``check_*`` per kind, the check lists, and plugin listing."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from novelmap.interfaces import plugin_kind
from novelmap.testing import acquisition, novelty, planners, segmenters, worlds
from novelmap.testing._base import Check, PluginUnderTest, as_plugin, run_checks

#: The checks of each kind of ``novelmap.interfaces.PLUGIN_KINDS`` (every kind has some).
CHECKS: dict[str, tuple[Check, ...]] = {
    "world": worlds.CHECKS,
    "segmenter": segmenters.CHECKS,
    "novelty": novelty.CHECKS,
    "planner": planners.CHECKS,
    "acquisition": acquisition.CHECKS,
}


def checks_for(kind: str) -> tuple[Check, ...]:
    """The named checks every plugin of ``kind`` is held to, in the order they run."""
    return CHECKS[plugin_kind(kind).name]  # a ValueError naming the kinds for any other


def _check(kind: str, subject: Any, params: Mapping[str, Any] | None, skip: Iterable[str]):
    plugin = as_plugin(kind, subject, params=params)
    plugin = PluginUnderTest(
        plugin.kind,
        plugin.name,
        plugin.factory,
        {**plugin.skip, **dict.fromkeys(skip, "skipped by the caller")},
        plugin.label,
    )
    return run_checks(plugin, checks_for(kind))


def check_world(
    world: Any, *, params: Mapping[str, Any] | None = None, skip: Iterable[str] = ()
) -> list[str]:
    """Run every world check on ``world``: a ``WorldSource`` instance, a factory of them,
    a registry ``PluginSpec`` (built with ``params``) or a ``PluginUnderTest``.

    Returns the names of the checks run; the first failure raises
    ``AssertionError`` naming the check and the plugin. ``skip`` leaves checks out.
    """
    return _check("world", world, params, skip)


def check_segmenter(
    segmenter_factory: Any, *, params: Mapping[str, Any] | None = None, skip: Iterable[str] = ()
) -> list[str]:
    """Run every segmenter check on fresh segmenters from ``segmenter_factory`` (a class,
    a callable, a ``PluginSpec`` with ``params`` or a ``PluginUnderTest``); see
    :func:`check_world` for what it returns and raises."""
    return _check("segmenter", segmenter_factory, params, skip)


def check_novelty_estimator(
    estimator_factory: Any, *, params: Mapping[str, Any] | None = None, skip: Iterable[str] = ()
) -> list[str]:
    """Run every novelty-estimator check on fresh estimators from ``estimator_factory``,
    fitted on toy mosaics with the kit's ``ToySegmenter``; see :func:`check_world`."""
    return _check("novelty", estimator_factory, params, skip)


def check_planner(
    planner_factory: Any, *, params: Mapping[str, Any] | None = None, skip: Iterable[str] = ()
) -> list[str]:
    """Run every planner check on fresh planners from ``planner_factory`` over
    hypothesis-drawn missions; see :func:`check_world`."""
    return _check("planner", planner_factory, params, skip)


def check_acquisition_rule(
    rule_factory: Any, *, params: Mapping[str, Any] | None = None, skip: Iterable[str] = ()
) -> list[str]:
    """Run every acquisition-rule check on fresh rules from ``rule_factory`` over toy
    candidates, with the kit's ``ToySegmenter`` as the model; see :func:`check_world`."""
    return _check("acquisition", rule_factory, params, skip)


def registered_plugins(
    kind: str,
    *,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    skip: Mapping[str, Mapping[str, str]] | None = None,
    names: Iterable[str] | None = None,
    distribution: str | None = None,
    registry: Any = None,
) -> list[PluginUnderTest]:
    """Every registered plugin of ``kind`` (built-in or installed) as a ``PluginUnderTest``.

    ``params`` gives parameters per plugin name (e.g. small sizes for worlds,
    few training steps), ``skip`` per plugin name the checks that do not apply
    and why; ``names`` or ``distribution`` narrow the list. ``registry``
    defaults to ``novelmap.registry.get_registry()``.
    """
    if registry is None:
        from novelmap.registry import get_registry

        registry = get_registry()
    params, skip = params or {}, skip or {}
    wanted = None if names is None else set(names)
    out = []
    for spec in registry.specs(kind):
        if wanted is not None and spec.name not in wanted:
            continue
        if distribution is not None and spec.distribution != distribution:
            continue
        plugin = as_plugin(kind, spec, params=params.get(spec.name), skip=skip.get(spec.name))
        out.append(plugin)
    if wanted is not None and (missing := wanted - {p.name for p in out}):
        raise ValueError(f"no registered {kind} plugin named {', '.join(sorted(missing))}")
    return out
