"""The planner service: ``novelmap serve CONFIG`` answers a drone's images with waypoints.

A companion computer posts the image it took at its current cell and gets
the next cell back (``docs/serve.md``). The service holds, per session, the
segmenter, the novelty estimator and the planners of a pipeline config, and
runs the pipeline's own mission steps (``novelmap.mission``,
``novelmap.mission.flight.Flight``), so a replayed world flies what ``novelmap run``
flies. Sessions persist in a state directory across restarts.

Without a drone, :class:`Camera` (``novelmap.serve.camera``) plays the
camera and the annotator from a config's world.
"""

from __future__ import annotations

from novelmap.serve.camera import Camera
from novelmap.serve.server import default_state_dir, prepare, run_service

__all__ = ["Camera", "default_state_dir", "prepare", "run_service"]
