"""Hook implementations: what novelmap finds through the ``novelmap`` entry point."""

from __future__ import annotations

from novelmap.api import hookimpl

from novelmap_gradient.planner import GradientAscentPlanner


@hookimpl
def novelmap_register_planners(register) -> None:
    register(
        "gradient_ascent",
        GradientAscentPlanner,
        description="greedy ascent of the heatmap gradient, never stranded from home",
    )
