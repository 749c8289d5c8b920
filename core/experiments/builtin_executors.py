"""The built-in matrix executors, ``local`` and ``ray``: a plugin like any other.

novelmap's distribution names this module in the ``novelmap`` entry-point
group (``executors``), exactly as a third-party package names its own plugin
module, so the kernel's plugin manager loads it with the other plugins: its
``novelmap_addhooks`` adds the experiment application's hooks
(``novelmap.experiments.hookspecs``) and its ``novelmap_register_executors``
registers the two executors. The executor classes are imported only when one
is built, so loading the plugin costs a ``novelmap run`` nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from novelmap import hookimpl
from novelmap.errors import UserError
from novelmap.experiments import hookspecs

if TYPE_CHECKING:
    import pluggy

    from novelmap.experiments.executors import Executor

#: The plugin name this module has in the plugin manager (its entry point's name).
PLUGIN_NAME = "executors"


def local_executor(workers: int | None = None, address: str | None = None) -> Executor:
    """``local``: ``workers`` runs at once on this machine (``spawn``ed processes), one per
    core by default; with one worker the runs execute in this process, one after another."""
    from novelmap.experiments.executors import LocalExecutor

    if address:
        raise UserError("--ray-address: only used with --executor ray")
    return LocalExecutor(workers)


def ray_executor(workers: int | None = None, address: str | None = None) -> Executor:
    """``ray``: each run a Ray task, on a local Ray instance or the cluster at ``address``."""
    from novelmap.experiments.executors import RayExecutor, import_ray

    import_ray()  # a missing ray is a one-line error now, not when the runs start
    return RayExecutor(workers, address)


@hookimpl
def novelmap_addhooks(pluginmanager: pluggy.PluginManager) -> None:
    hookspecs.add_to(pluginmanager)


@hookimpl
def novelmap_register_executors(register) -> None:
    register(
        "local",
        local_executor,
        description="this machine: a process pool of --workers, in-process with --workers 1",
    )
    register(
        "ray",
        ray_executor,
        description="Ray tasks, on a local instance or the cluster at --ray-address "
        "(pip install 'novelmap[ray]')",
    )
