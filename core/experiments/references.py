"""Reference arms of a matrix, recognised from a run's resolved config (never from names).

The definitions are the summary's (:mod:`novelmap.experiments.summary`, whose
module docstring documents them); this module holds the rules that recognise an
arm and pair a method with the reference it is compared against:

* ``ceiling``: ``missions.candidates: survey`` and no ``missions.annotation_budget``
  (the segmenter trained on every survey cell);
* ``random_pool``: ``missions.candidates: survey``, a budget and a control
  acquisition rule (run.json ``roles.acquisition == "control"``; for runs written
  before the role was recorded, ``acquisition.name == "random"``);
* ``random_walk``: ``planner.name == "random_walk"`` with the flown candidates.

A config written before the ``acquisition`` section and ``missions.candidates``
existed reads as their defaults (the default rule, flown cells).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

from novelmap.config import DEFAULT_PLUGINS

CEILING = "ceiling"
RANDOM_POOL = "random_pool"
RANDOM_WALK = "random_walk"
#: The acquisition role of a rule blind to every signal (``AcquisitionTags.role``).
CONTROL = "control"
#: The acquisition rule of runs written before run.json recorded its role that is the control.
LEGACY_CONTROL_RULE = "random"
#: The planner of the random-walk reference.
RANDOM_WALK_PLANNER = "random_walk"
#: The acquisition rule a config without the section runs.
DEFAULT_ACQUISITION = DEFAULT_PLUGINS.get("acquisition", "novelty_diversity")
#: The share of the ceiling's mean final mIoU the "labels to the ceiling" target is.
CEILING_SHARE = 0.9


def _section(config: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    section = config.get(name) if isinstance(config, Mapping) else None
    return section if isinstance(section, Mapping) else {}


def acquisition_name(config: Mapping[str, Any]) -> str:
    """The acquisition rule a config runs (the default one where it names none)."""
    name = _section(config, "acquisition").get("name")
    return name if isinstance(name, str) and name else DEFAULT_ACQUISITION


def acquisition_role(config: Mapping[str, Any], roles: Mapping[str, Any] | None = None) -> Any:
    """The rule's role: run.json's ``roles.acquisition`` where it has the key, else by
    name for the built-in control (runs written before the role was recorded)."""
    if isinstance(roles, Mapping) and "acquisition" in roles:
        return roles["acquisition"]
    return CONTROL if acquisition_name(config) == LEGACY_CONTROL_RULE else None


def reference_of(config: Mapping[str, Any], roles: Mapping[str, Any] | None = None) -> str | None:
    """``"ceiling"``, ``"random_pool"``, ``"random_walk"`` or ``None`` for a resolved config
    and its run.json ``roles`` (``None``: not recorded)."""
    missions = _section(config, "missions")
    if missions.get("candidates", "flown") == "survey":
        if missions.get("annotation_budget") is None:
            return CEILING
        return RANDOM_POOL if acquisition_role(config, roles) == CONTROL else None
    if _section(config, "planner").get("name") == RANDOM_WALK_PLANNER:
        return RANDOM_WALK
    return None


def world_key(config: Mapping[str, Any]) -> str:
    """Runs whose ``world`` sections are equal share a key (and so a ceiling)."""
    return json.dumps(config.get("world"), sort_keys=True, separators=(",", ":"), default=str)


def world_text(config: Mapping[str, Any]) -> str:
    """The ``world`` section in one short line: its name and params."""
    world = _section(config, "world")
    params = world.get("params") or {}
    name = str(world.get("name", "?"))
    if not params:
        return name
    return f"{name} {json.dumps(params, sort_keys=True, separators=(', ', ': '), default=str)}"


def agreement(a: Mapping[str, Any], b: Mapping[str, Any]) -> int:
    """How many axes two methods' assignments give the same value."""
    return sum(1 for k in a.keys() & b.keys() if json.dumps(a[k]) == json.dumps(b[k]))


def pick(assignment: Mapping[str, Any], candidates: Sequence[Any]) -> Any | None:
    """The candidate (with an ``assignment``) agreeing with ``assignment`` on the most
    axes, the first in matrix order on a tie; ``None`` without candidates."""
    best = None
    for c in candidates:
        if best is None or agreement(assignment, c.assignment) > agreement(
            assignment, best.assignment
        ):
            best = c
    return best


def ratio(value: float | None, reference: float | None) -> float | None:
    """``value / reference``; ``None`` where either is missing or the reference is 0."""
    if value is None or reference is None or reference == 0:
        return None
    return value / reference
