"""novelmap's conformance checks on the installed ``gradient_ascent`` planner.

Run with the package installed (``pip install -e examples/novelmap-gradient``,
then ``pytest examples/novelmap-gradient/tests``): the planner is looked up
through its entry point, so this also checks the registration.
"""

from novelmap.testing import parametrize_with_checks, registered_plugins


@parametrize_with_checks(registered_plugins("planner", names=["gradient_ascent"]))
def test_gradient_ascent_conforms(plugin, check):
    check(plugin)
