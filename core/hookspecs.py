"""Every hook novelmap calls. A plugin implements any of them with ``@novelmap.hookimpl``.

Registration hooks hand the plugin a ``register`` callable (in the manner of
tox's ``tox_register_tox_env(register)``)::

    register(name, factory, params=ParamsModel, description="one line")

``factory`` is called with the validated parameters as keyword arguments and
returns the plugin's object (a ``WorldSource``, ``Segmenter``,
``NoveltyEstimator`` or ``Planner``). ``params`` is a pydantic model with
``extra="forbid"``, a default and a description for every field; the pipeline
config validates ``<section>.params`` against it. Every hook below is
documented with an example in ``docs/plugins.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from novelmap.records import MissionRecord

PROJECT = "novelmap"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def novelmap_register_worlds(register) -> None:
    """Register world sources: terrain the drone flies over, with ground truth.

    The factory returns a ``novelmap.interfaces.WorldSource`` whose ``load()``
    gives a ``World``.
    """


@hookspec
def novelmap_register_segmenters(register) -> None:
    """Register semantic segmenters (``novelmap.interfaces.Segmenter``)."""


@hookspec
def novelmap_register_novelty(register) -> None:
    """Register novelty estimators (``novelmap.interfaces.NoveltyEstimator``).

    Estimators return patch-wise heatmaps where higher means more novel.
    """


@hookspec
def novelmap_register_planners(register) -> None:
    """Register online path planners (``novelmap.interfaces.Planner``)."""


@hookspec
def novelmap_mission_finished(record: MissionRecord) -> None:
    """Called after each mission with its metrics record (for loggers and live
    dashboards): a ``novelmap.records.MissionRecord``, typed fields and a
    read-only mapping of the JSON line written to ``metrics.jsonl``
    (``record.miou`` or ``record["miou"]``; ``record.to_json()`` for the dict).
    Return values are ignored."""
