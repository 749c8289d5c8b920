"""The plugin manager: entry-point discovery, registration and look-up by kind and name."""

from __future__ import annotations

import difflib
import importlib.metadata
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import pluggy
from pydantic import BaseModel

from novelmap import hookspecs
from novelmap.errors import UserError
from novelmap.interfaces import KINDS, PLUGIN_KINDS
from novelmap.params import Configurable, NoParams

ENTRY_POINT_GROUP = "novelmap"
#: Set to a non-empty value to load only novelmap's own built-in plugins.
DISABLE_AUTOLOAD_ENV = "NOVELMAP_DISABLE_PLUGIN_AUTOLOAD"
BUILTIN_DISTRIBUTION = "novelmap"


@dataclass(frozen=True)
class PluginSpec:
    """One registered plugin: what it is, who provided it, what it accepts."""

    kind: str
    name: str
    factory: Callable[..., Any]
    params: type[BaseModel]
    description: str
    distribution: str

    def build(self, params: BaseModel | dict | None = None) -> Any:
        """Validate ``params`` (unless already a model) and call the factory."""
        if not isinstance(params, self.params):
            params = self.params.model_validate(params or {})
        return self.factory(**params.model_dump())


class Registry:
    """Every registered plugin, by kind and name."""

    def __init__(self, pm: pluggy.PluginManager, provided_by: dict[str, str] | None = None) -> None:
        self.pm = pm
        self._specs: dict[str, dict[str, PluginSpec]] = {k: {} for k in KINDS}
        for kind in PLUGIN_KINDS:
            call_registration_hook(
                pm,
                kind.hook,
                lambda _plugin, dist, kind=kind.name: self._registrar(kind, dist),
                provided_by or {},
            )

    def _registrar(self, kind: str, dist: str):
        def register(
            name: str,
            factory: Callable[..., Any],
            params: type[BaseModel] | None = None,
            description: str = "",
        ) -> None:
            check_new_name(self._specs[kind], name, f"{kind} plugin", dist, "distribution")
            declared = _declared_params(factory)
            if params is None:
                params = declared or NoParams
            elif declared is not None and params is not declared:
                raise RuntimeError(
                    f"{kind} plugin {name!r}: registered with params {params.__name__}, but "
                    f"{factory.__name__}.Params is {declared.__name__}; leave params out"
                )
            if params.model_config.get("extra") != "forbid":
                raise RuntimeError(
                    f"{kind} plugin {name!r}: its params model must forbid extra keys"
                )
            self._specs[kind][name] = PluginSpec(kind, name, factory, params, description, dist)

        return register

    def names(self, kind: str) -> list[str]:
        return sorted(self._specs[kind])

    def specs(self, kind: str | None = None) -> list[PluginSpec]:
        kinds = [kind] if kind else list(KINDS)
        return [self._specs[k][n] for k in kinds for n in sorted(self._specs[k])]

    def get(self, kind: str, name: str, where: str | None = None) -> PluginSpec:
        """Look a plugin up; an unknown name is a ``UserError`` listing the known ones."""
        try:
            return self._specs[kind][name]
        except KeyError:
            pass
        known = self.names(kind)
        hint = difflib.get_close_matches(str(name), known, n=1)
        msg = f"{where or kind}: unknown {kind} plugin {name!r}"
        if hint:
            msg += f"; did you mean {hint[0]!r}?"
        msg += f" (registered: {', '.join(known) or 'none'})"
        raise UserError(msg + _autoload_off_note())

    def build(self, kind: str, name: str, params: BaseModel | dict | None = None) -> Any:
        return self.get(kind, name).build(params)


def call_registration_hook(
    pm: pluggy.PluginManager,
    hook: str,
    registrar: Callable[[str, str], Callable[..., None]],
    provided_by: dict[str, str],
) -> None:
    """Call the registration hook ``hook`` once for each plugin on ``pm``, with
    ``register=registrar(plugin name, distribution)``, so that every spec knows the
    plugin and the distribution that registered it (the plugin's name where no
    entry point provided it). Every plugin kind's registry is filled this way, the
    experiment application's executors (``novelmap_register_executors``) too."""
    plugins = pm.get_plugins()
    for plugin in plugins:
        name = pm.get_name(plugin) or "?"
        others = [p for p in plugins if p is not plugin]
        caller = pm.subset_hook_caller(hook, remove_plugins=others)
        caller(register=registrar(name, provided_by.get(name, name)))


def check_new_name(specs: dict[str, Any], name: str, what: str, by: str, field: str) -> None:
    """Refuse a second registration of ``name`` among ``specs`` (``RuntimeError`` naming
    both registrants: the earlier spec's attribute ``field`` and ``by``)."""
    if name in specs:
        prev = getattr(specs[name], field)
        raise RuntimeError(f"{what} {name!r} registered twice ({prev} and {by})")


def entry_point_distributions() -> dict[str, str]:
    """The distribution of every entry point of the ``novelmap`` group, by its name."""
    return {
        ep.name: ep.dist.name if ep.dist is not None else "?"
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    }


def _autoload_off_note() -> str:
    """Why a plugin may be missing: ``NOVELMAP_DISABLE_PLUGIN_AUTOLOAD`` skips third parties."""
    if not os.environ.get(DISABLE_AUTOLOAD_ENV):
        return ""
    skipped = sorted(set(entry_point_distributions().values()) - {BUILTIN_DISTRIBUTION})
    what = f" ({', '.join(skipped)})" if skipped else ""
    return (
        f"; {DISABLE_AUTOLOAD_ENV} is set, so only novelmap's built-ins are loaded and "
        f"{len(skipped)} installed plugin distributions{what} are not: unset it to use them"
    )


def _unknown_hooks(pm: pluggy.PluginManager, plugin: object) -> str:
    """The hooks ``plugin`` implements that no hookspec declares, each with a did-you-mean."""
    known = [name for name, caller in vars(pm.hook).items() if getattr(caller, "spec", None)]
    parts = []
    for name, caller in sorted(vars(pm.hook).items()):
        if getattr(caller, "spec", True) is not None:
            continue
        if not any(impl.plugin is plugin for impl in caller.get_hookimpls()):
            continue
        hint = difflib.get_close_matches(name, known, n=1)
        parts.append(f"{name!r}" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
    return ", ".join(parts)


def _declared_params(factory: Callable[..., Any]) -> type[BaseModel] | None:
    """``factory.Params`` for a ``Configurable`` class, else ``None``."""
    if isinstance(factory, type) and issubclass(factory, Configurable):
        return factory.Params
    return None


def new_plugin_manager() -> pluggy.PluginManager:
    """An empty PluginManager with novelmap's hookspecs.

    ``novelmap_addhooks`` is called (historically) for every plugin registered
    on it from now on, so a plugin's own hookspecs are added as it is registered.
    """
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.hook.novelmap_addhooks.call_historic(kwargs={"pluginmanager": pm})
    return pm


def make_plugin_manager(
    autoload: bool | None = None,
) -> tuple[pluggy.PluginManager, dict[str, str]]:
    """A PluginManager with novelmap's hookspecs and the entry-point plugins loaded.

    Returns the manager and, per plugin name, the distribution that provided it.
    With autoload off (``NOVELMAP_DISABLE_PLUGIN_AUTOLOAD`` set) only the entry
    points of novelmap's own distribution are loaded: the built-ins go through
    exactly the same path as third-party plugins, they are just not filtered out.
    Hooks that plugins declare (``novelmap_addhooks``, e.g. the experiment
    application's ``novelmap_register_executors``) are known before the check
    that every implemented hook is declared.
    """
    if autoload is None:
        autoload = not os.environ.get(DISABLE_AUTOLOAD_ENV)
    pm = new_plugin_manager()
    provided_by: dict[str, str] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        if not autoload and dist != BUILTIN_DISTRIBUTION:
            continue
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken third-party plugin names itself
            raise UserError(
                f"plugin {ep.name!r} from distribution {dist!r} failed to import: {exc} "
                f"(set {DISABLE_AUTOLOAD_ENV}=1 to load only the built-ins)"
            ) from exc
        try:
            pm.register(plugin, name=ep.name)
        except pluggy.PluginValidationError as exc:
            # A known hook with arguments its spec does not have: pluggy's last line says which.
            why = str(exc).strip().splitlines()[-1]
            raise UserError(
                f"plugin {ep.name!r} from distribution {dist!r}: {why} "
                f"(hooks and their arguments are listed in novelmap.hookspecs; "
                f"set {DISABLE_AUTOLOAD_ENV}=1 to load only the built-ins)"
            ) from None
        provided_by[ep.name] = dist
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        # A misspelt hook would otherwise be silently never called.
        name = pm.get_name(exc.plugin)
        hooks = _unknown_hooks(pm, exc.plugin) or repr(str(exc))
        raise UserError(
            f"plugin {name!r} from distribution {provided_by.get(name, '?')!r} implements "
            f"an unknown hook {hooks} (hooks are listed in novelmap.hookspecs; "
            f"set {DISABLE_AUTOLOAD_ENV}=1 to load only the built-ins)"
        ) from None
    return pm, provided_by


def plugins_markdown(specs: list[PluginSpec]) -> str:
    """A Markdown reference of plugins and their parameters (``docs/plugin-params.md``)."""
    out = [
        "# Plugin parameters",
        "",
        "Generated by `novelmap plugins --markdown`; a test keeps it in step with the code.",
    ]
    for spec in specs:
        out += ["", f"## {spec.kind} `{spec.name}`", "", spec.description or "", ""]
        fields = spec.params.model_fields
        if not fields:
            out.append("No parameters.")
            continue
        out += ["| parameter | default | meaning |", "|---|---|---|"]
        for fname, field in fields.items():
            default = field.get_default(call_default_factory=True)
            text = (field.description or "").replace("|", "\\|")
            out.append(f"| `{fname}` | `{default!r}` | {text} |")
    return "\n".join(out) + "\n"


@lru_cache(maxsize=2)
def _cached_registry(autoload: bool) -> Registry:
    return Registry(*make_plugin_manager(autoload))


def get_registry() -> Registry:
    """The process-wide registry (built once per autoload setting)."""
    return _cached_registry(not os.environ.get(DISABLE_AUTOLOAD_ENV))
