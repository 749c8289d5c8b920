"""Shared test settings: quiet, single-threaded torch, no stray run directories; and
``cli_with_run``, the command line with ``novelmap.run`` replaced."""

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

#: The modules whose float results come from torch's CPU kernels: ``make test``
#: runs them a second time under ``ATEN_CPU_CAPABILITY=default`` (marker
#: ``numerical``), standing in for a CPU with other vector units, so their
#: tolerances are ones a float32 computation keeps on any x86 or ARM machine.
NUMERICAL_MODULES = frozenset(
    {
        "test_acquisition_rules",
        "test_evaluation",
        "test_metrics",
        "test_novelty_flow",
        "test_novelty_knn",
        "test_novelty_knn_search",
        "test_novelty_mc_dropout",
        "test_novelty_softmax",
        "test_segmenter_fcn",
        "test_segmenter_network",
        "test_segmenter_training",
    }
)


def pytest_addoption(parser):
    parser.addoption(
        "--numerical-only",
        action="store_true",
        help="collect only the modules of NUMERICAL_MODULES (make test's second pass)",
    )


def pytest_ignore_collect(collection_path, config):
    if (
        config.getoption("numerical_only")
        and collection_path.suffix == ".py"
        and collection_path.name.startswith("test_")
        and collection_path.stem not in NUMERICAL_MODULES
    ):
        return True
    return None


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.stem in NUMERICAL_MODULES:
            item.add_marker(pytest.mark.numerical)


@pytest.fixture(autouse=True, scope="session")
def _torch_threads():
    # Tests run on 2 cores next to each other; one thread each keeps them predictable.
    import torch

    torch.set_num_threads(1)
    yield


@pytest.fixture
def cli_with_run(monkeypatch, capsys):
    """``call(run, *argv)``: the command line's exit code and stderr for ``argv`` (by default
    ``run whatever.yaml``), with ``novelmap.run`` replaced by ``run``; an exception in place
    of a function is what the replacement raises."""
    import novelmap
    from novelmap import cli

    def call(run, *argv: str) -> tuple[int, str]:
        def raising(*args, **kwargs):
            raise run

        monkeypatch.setattr(novelmap, "run", raising if isinstance(run, BaseException) else run)
        code = cli.main(list(argv) or ["run", "whatever.yaml"])
        return code, capsys.readouterr().err

    return call
