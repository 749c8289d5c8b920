"""What every kind of check shares: the plugin under test, named checks and how they fail.

A check is a function ``check(subject)`` that raises ``AssertionError`` when a
rule is broken. :func:`run_check` turns whatever it raises into one
``AssertionError`` naming the check and the plugin, so that a failing
conformance test reads ``planner 'spiral' failed check 'stays_on_grid': ...``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from novelmap.errors import PluginError
from novelmap.interfaces import PLUGIN_KINDS, WorldSource, plugin_kind
from novelmap.plugin_checks import one_line, plugin_label

# The kinds and their interfaces: the registry's own table, ``PLUGIN_KINDS``.


@dataclass(frozen=True)
class PluginUnderTest:
    """One plugin to check: its kind, a name for messages and a factory of fresh instances.

    ``factory()`` must return a new, unfitted instance on every call (a class,
    a registry ``PluginSpec.build`` with fixed parameters, a lambda).
    ``skip`` maps check names to the reason they do not apply to this plugin
    (scikit-learn's ``_xfail_checks``); :func:`run_checks` leaves them out and
    ``parametrize_with_checks`` marks them skipped.
    """

    kind: str
    name: str
    factory: Callable[[], Any]
    skip: Mapping[str, str] = field(default_factory=dict)
    label: str = ""

    def __post_init__(self) -> None:
        plugin_kind(self.kind)  # a ValueError naming the kinds for any other
        if not self.label:
            object.__setattr__(self, "label", f"{self.kind} plugin '{self.name}'")

    def build(self) -> Any:
        """A fresh instance, checked to implement the kind's interface."""
        obj = self.factory()
        interface = plugin_kind(self.kind).interface
        if not isinstance(obj, interface):
            raise AssertionError(
                f"the factory returned {type(obj).__name__}, not a {interface.__name__}"
            )
        return obj

    def __str__(self) -> str:  # pytest ids
        return f"{self.kind}:{self.name}"


@dataclass(frozen=True)
class Check:
    """A named rule of one kind; ``run(plugin)`` raises ``AssertionError`` when broken."""

    kind: str
    name: str
    run: Callable[[PluginUnderTest], None]

    def __call__(self, plugin: PluginUnderTest) -> None:
        run_check(self, plugin)

    def __str__(self) -> str:  # pytest ids
        return self.name


def checks_of(kind: str, *functions: Callable[[PluginUnderTest], None]) -> tuple[Check, ...]:
    """The checks of ``kind``, each named after its function without ``check_``."""
    return tuple(Check(kind, f.__name__.removeprefix("check_"), f) for f in functions)


def run_check(check: Check, plugin: PluginUnderTest) -> None:
    """Run one check; any failure becomes an ``AssertionError`` naming check and plugin."""
    if check.kind != plugin.kind:
        raise ValueError(f"check {check.name!r} is for {check.kind} plugins, not {plugin.kind}")
    try:
        check.run(plugin)
    except Exception as exc:
        # The host's own rule checks raise PluginError: those are broken rules too.
        rule = isinstance(exc, AssertionError | PluginError)
        what = "" if rule else f"raised {type(exc).__name__}: "
        detail = one_line(str(exc), 1000) or "(no message)"
        raise AssertionError(f"{plugin.label} failed check '{check.name}': {what}{detail}") from exc


def run_checks(plugin: PluginUnderTest, checks: Iterable[Check]) -> list[str]:
    """Run every check not in ``plugin.skip``, stopping at the first failure; return their names."""
    ran = []
    for check in checks:
        if check.name in plugin.skip:
            continue
        run_check(check, plugin)
        ran.append(check.name)
    return ran


def as_plugin(
    kind: str,
    subject: Any,
    *,
    name: str | None = None,
    params: Mapping[str, Any] | None = None,
    skip: Mapping[str, str] | None = None,
) -> PluginUnderTest:
    """``subject`` as a :class:`PluginUnderTest` of ``kind``.

    ``subject`` may already be one, a registry ``PluginSpec`` (built with
    ``params``), a class or other factory of fresh instances, or, for worlds
    only, a ``WorldSource`` instance (loading does not change it).
    """
    if isinstance(subject, PluginUnderTest):
        if subject.kind != kind:
            raise ValueError(f"{subject} is a {subject.kind} plugin, not a {kind} plugin")
        return subject
    skip = dict(skip or {})
    if hasattr(subject, "build") and hasattr(subject, "distribution"):  # a PluginSpec
        if subject.kind != kind:
            raise ValueError(f"{plugin_label(subject)} is not a {kind} plugin")
        spec, values = subject, dict(params or {})
        return PluginUnderTest(
            kind,
            name or spec.name,
            lambda: spec.build(values),
            skip,
            label=plugin_label(spec),
        )
    if kind == "world" and isinstance(subject, WorldSource):
        source = subject
        return PluginUnderTest(kind, name or type(source).__name__, lambda: source, skip)
    if not callable(subject):
        raise TypeError(f"expected a factory of {kind} plugins, got {type(subject).__name__}")
    label = name or getattr(subject, "__name__", None) or type(subject).__name__
    return PluginUnderTest(kind, label, subject, skip)


def infer_kind(subject: Any) -> str:
    """The kind of a ``PluginUnderTest``, ``PluginSpec``, interface subclass or instance."""
    if isinstance(subject, PluginUnderTest) or (
        hasattr(subject, "build") and hasattr(subject, "distribution")
    ):
        return subject.kind
    for kind in PLUGIN_KINDS:
        interface = kind.interface
        if isinstance(subject, interface) or (
            isinstance(subject, type) and issubclass(subject, interface)
        ):
            return kind.name
    interfaces = ", ".join(kind.interface.__name__ for kind in PLUGIN_KINDS)
    raise TypeError(
        f"cannot tell the kind of {subject!r}: pass a PluginUnderTest, a registry PluginSpec "
        f"or a subclass of one of the interfaces ({interfaces})"
    )


def check_get_params(plugin: PluginUnderTest) -> None:
    """Where the plugin has ``get_params()`` (scikit-learn style), it returns a dict of its
    constructor parameters: a new instance built from them returns the same dict."""
    obj = plugin.build()
    if not callable(getattr(obj, "get_params", None)):
        return
    params = obj.get_params()
    assert isinstance(params, dict) and all(isinstance(k, str) for k in params), (
        f"get_params() returned {params!r}; expected a dict of parameter names"
    )
    again = type(obj)(**params).get_params()
    assert again == params, f"{type(obj).__name__}(**get_params()).get_params() gave {again!r}"


def expect_refusal_before_fit(call: Callable[[], Any], what: str) -> None:
    """``call()`` on an unfitted plugin must raise: whatever it returned instead would be
    made up (the ``AssertionError`` names ``what`` and the type it returned)."""
    try:
        out = call()
    except Exception:
        return
    raise AssertionError(
        f"{what} before fit() returned {type(out).__name__}; expected an exception"
    )
