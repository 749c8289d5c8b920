"""Conformance tests for novelmap plugins, in the spirit of scikit-learn's ``check_estimator``.

Every plugin kind has a list of named checks (``checks_for(kind)``) that hold
it to its interface and to the host's rules; ``check_world``,
``check_segmenter``, ``check_novelty_estimator``, ``check_planner`` and
``check_acquisition_rule`` run them all and raise ``AssertionError`` naming the check and the plugin at the
first failure. In a test suite, ``parametrize_with_checks`` makes each
``(plugin, check)`` its own test, and ``registered_plugins(kind)`` lists the
installed plugins, built-in or third-party, so all go through the same checks::

    from novelmap.testing import parametrize_with_checks, registered_plugins

    @parametrize_with_checks(registered_plugins("planner", distribution="my-dist"))
    def test_conformance(plugin, check):
        check(plugin)

The kit needs pytest and hypothesis (``pip install novelmap[dev]``). Novelty
estimators are fitted with ``toys.ToySegmenter`` on toy colour mosaics;
planners fly hypothesis-drawn missions with the fake camera of ``flights``.
"""

from novelmap.testing._base import Check, PluginUnderTest, run_check, run_checks
from novelmap.testing.api import (
    check_acquisition_rule,
    check_novelty_estimator,
    check_planner,
    check_segmenter,
    check_world,
    checks_for,
    registered_plugins,
)
from novelmap.testing.parametrize import parametrize_with_checks, plugin_checks
from novelmap.testing.toys import ToySegmenter

__all__ = [
    "Check",
    "PluginUnderTest",
    "ToySegmenter",
    "check_acquisition_rule",
    "check_novelty_estimator",
    "check_planner",
    "check_segmenter",
    "check_world",
    "checks_for",
    "parametrize_with_checks",
    "plugin_checks",
    "registered_plugins",
    "run_check",
    "run_checks",
]
