"""novelmap's conformance checks on the installed ``mahalanobis`` estimator.

Run with the package installed (``pip install -e examples/novelmap-mahalanobis``,
then ``pytest examples/novelmap-mahalanobis/tests``): the estimator is looked
up through its entry point, so this also checks the registration. Each
``(plugin, check)`` pair is its own test, e.g.
``test_mahalanobis_conforms[novelty:mahalanobis-novel_image_scores_higher]``.
"""

from novelmap.testing import parametrize_with_checks, registered_plugins


@parametrize_with_checks(
    registered_plugins("novelty", names=["mahalanobis"], params={"mahalanobis": {"shrinkage": 0.1}})
)
def test_mahalanobis_conforms(plugin, check):
    check(plugin)
