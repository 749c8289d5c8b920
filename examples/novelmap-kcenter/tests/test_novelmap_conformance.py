"""novelmap's conformance checks on the installed ``ranked_kcenter`` acquisition rule.

Run with the package installed (``pip install -e examples/novelmap-kcenter``,
then ``pytest examples/novelmap-kcenter/tests``): the rule is looked up
through its entry point, so this also checks the registration. Each
``(plugin, check)`` pair is its own test, e.g.
``test_ranked_kcenter_conforms[acquisition:ranked_kcenter-selects_budget]``.
"""

from novelmap.testing import parametrize_with_checks, registered_plugins


@parametrize_with_checks(registered_plugins("acquisition", names=["ranked_kcenter"]))
def test_ranked_kcenter_conforms(plugin, check):
    check(plugin)
