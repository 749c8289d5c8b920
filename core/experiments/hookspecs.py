"""The hooks of the experiment application, on the kernel's plugin manager.

They are added to the plugin manager by the application's built-in plugin
(``novelmap.experiments.builtin_executors``, its ``novelmap_addhooks``) as the
plugin manager loads it through the ``novelmap`` entry-point group, like any
plugin, so that third-party plugins may implement them; :func:`add_to` adds
them to a plugin manager built by hand. Implementations use
``@novelmap.hookimpl``, as for the kernel's hooks; every hook is documented
with an example in ``docs/plugins.md``.
"""

from __future__ import annotations

import sys

import pluggy

from novelmap.hookspecs import PROJECT

hookspec = pluggy.HookspecMarker(PROJECT)


@hookspec
def novelmap_register_executors(register) -> None:
    """Register matrix executors: where ``novelmap matrix`` runs a matrix's runs.

    ``register(name, factory, description="one line")`` adds one; ``name`` is
    what ``--executor`` selects. ``factory(workers=..., address=...)`` is called
    with ``--workers`` (runs at once, ``None`` for the executor's default) and
    ``--ray-address`` (a cluster to join, ``None`` when not given; an executor
    without one raises a ``UserError`` naming the option) and returns a
    ``novelmap.api.Executor``, whose ``run(tasks, run_fn)`` yields one
    ``RunOutcome`` per task, in the order they finish (``novelmap.api`` also
    has ``RunTask``, ``RunOutcome``, ``RunFunction`` and ``execute_run``).
    """


def add_to(pm: pluggy.PluginManager) -> None:
    """Add the hooks of this module to ``pm``, unless it has them already."""
    hook = getattr(pm.hook, "novelmap_register_executors", None)
    if hook is None or not hook.has_spec():
        pm.add_hookspecs(sys.modules[__name__])
