"""novelmap-gradient: an example third-party novelmap planner.

It adds the planner ``gradient_ascent`` (:mod:`.planner`) and registers it in
:mod:`.plugin`.
"""

from __future__ import annotations

from novelmap_gradient.planner import GradientAscentParams, GradientAscentPlanner

__all__ = ["GradientAscentParams", "GradientAscentPlanner"]
