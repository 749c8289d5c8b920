"""novelmap: novelty-driven data collection with drones.

Plugins implement the interfaces in ``novelmap.interfaces`` and register
through the hooks in ``novelmap.hookspecs``; ``novelmap.run`` runs a pipeline.
"""

from __future__ import annotations

from novelmap.hookspecs import hookimpl
from novelmap.version import __version__


def run(config, *, out=None, overrides=(), progress=False, fresh=False):
    """Run a pipeline from a config file path, a dict or a ``PipelineConfig``.

    Returns the ``RunResult`` (per-mission metrics and the run directory). A
    run directory holding an interrupted run of the same config is resumed.
    """
    from novelmap.mission.run import run_pipeline

    return run_pipeline(config, out=out, overrides=overrides, progress=progress, fresh=fresh)


__all__ = ["__version__", "hookimpl", "run"]
