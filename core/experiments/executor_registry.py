"""The registered matrix executors: ``--executor NAME`` looked up among the plugins.

Filled by the same code as every plugin kind's registry
(``novelmap.registry.call_registration_hook``): the hook
``novelmap_register_executors`` is called once per plugin, so each spec knows
the plugin and the distribution that registered it. The built-in ``local`` and
``ray`` come from ``builtin_executors``, a plugin module like a third party's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pluggy

from novelmap.errors import PluginError, UserError
from novelmap.experiments import builtin_executors, hookspecs
from novelmap.experiments.executors import Executor
from novelmap.registry import (
    call_registration_hook,
    check_new_name,
    entry_point_distributions,
    get_registry,
)


@dataclass(frozen=True)
class ExecutorSpec:
    """One registered executor: its ``--executor`` name, factory and description, the
    plugin that registered it (its name in the plugin manager) and the distribution
    that provided that plugin (the plugin's name where it came from no entry point)."""

    name: str
    factory: Callable[..., Executor]
    description: str
    plugin: str
    distribution: str

    def build(self, workers: int | None = None, address: str | None = None) -> Executor:
        """``factory(workers=workers, address=address)``, checked to be an ``Executor``."""
        executor = self.factory(workers=workers, address=address)
        if not isinstance(executor, Executor):
            raise PluginError(
                f"its factory returned {type(executor).__name__}, not a novelmap.api.Executor",
                plugin=f"executor {self.name!r} (plugin {self.plugin!r})",
            )
        return executor


def executor_specs(pm: pluggy.PluginManager | None = None) -> dict[str, ExecutorSpec]:
    """Every executor registered through ``novelmap_register_executors``, by name (sorted).

    ``pm`` defaults to the process-wide registry's plugin manager, where the
    built-in executors come in through their entry point; a plugin manager
    without them (one built by hand) gets the hooks and the built-in plugin now.
    """
    if pm is None:
        pm = get_registry().pm
    hookspecs.add_to(pm)
    if not pm.is_registered(builtin_executors):
        free = pm.get_plugin(builtin_executors.PLUGIN_NAME) is None
        pm.register(builtin_executors, name=builtin_executors.PLUGIN_NAME if free else None)
    specs: dict[str, ExecutorSpec] = {}

    def registrar(plugin: str, distribution: str) -> Callable[..., None]:
        def register(name: str, factory: Callable[..., Executor], description: str = "") -> None:
            check_new_name(specs, name, "executor", plugin, "plugin")
            specs[name] = ExecutorSpec(name, factory, description, plugin, distribution)

        return register

    call_registration_hook(
        pm, "novelmap_register_executors", registrar, entry_point_distributions()
    )
    return dict(sorted(specs.items()))


def make_executor(
    name: str,
    workers: int | None = None,
    ray_address: str | None = None,
    pm: pluggy.PluginManager | None = None,
) -> Executor:
    """The registered executor ``name`` (``--executor``) with ``--workers`` and ``--ray-address``."""
    specs = executor_specs(pm)
    if name not in specs:
        raise UserError(f"--executor: expected one of {', '.join(specs)}, got {name!r}")
    return specs[name].build(workers, ray_address)
