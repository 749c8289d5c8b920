"""The example plugin packages as a user gets them: installed, found through their
entry points, passing novelmap's conformance kit with their own tests, the
acquisition rule in a pipeline; and the example planner ``gradient_ascent`` and
the example acquisition rule ``ranked_kcenter`` on small cases worked by hand."""

from __future__ import annotations

import json
import re
import sys

import numpy as np
import pytest
import yaml
from support_examples import EXAMPLES, install_examples, run_python

from novelmap.api import MissionMemory, MissionSpec, Observation
from novelmap.errors import UserError

sys.path.insert(0, str(EXAMPLES / "novelmap-gradient" / "src"))
sys.path.insert(0, str(EXAMPLES / "novelmap-kcenter" / "src"))

from novelmap_gradient import GradientAscentPlanner  # noqa: E402
from novelmap_kcenter import ranked_k_center  # noqa: E402

# -- installed: entry points and the packages' own conformance tests -------------------


@pytest.fixture(scope="module")
def examples_env(tmp_path_factory) -> tuple[dict[str, str], object]:
    root = tmp_path_factory.mktemp("examples")
    env = install_examples(root, "novelmap-mahalanobis", "novelmap-gradient", "novelmap-kcenter")
    return env, root


@pytest.mark.slow
@pytest.mark.parametrize(
    "package, tests",
    # One test per conformance check of the example's kind; novelmap-kcenter adds
    # 3 worked by hand to the 7 acquisition checks.
    [("novelmap-mahalanobis", 7), ("novelmap-gradient", 11), ("novelmap-kcenter", 10)],
)
def test_each_example_passes_the_conformance_kit_through_its_entry_point(
    examples_env, package, tests
):
    env, root = examples_env
    out = run_python(
        ["-m", "pytest", "tests", "-q", "-p", "no:cacheprovider"], env, cwd=root / package
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert re.search(rf"\b{tests} passed\b", out.stdout), out.stdout


@pytest.mark.parametrize(
    "kind, name, dist, shown",
    [
        ("planner", "gradient_ascent", "novelmap-gradient", ["revisit_penalty = 3.0"]),
        ("acquisition", "ranked_kcenter", "novelmap-kcenter", ["alpha = None", "batch_size = 32"]),
    ],
)
def test_an_installed_plugin_is_listed_with_its_distribution(examples_env, kind, name, dist, shown):
    env, _ = examples_env
    out = run_python(["-m", "novelmap.cli", "plugins", "--kind", kind], env)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    [header] = [line for line in lines if line.split()[:2] == [kind, name]]
    assert f"[{dist}]" in header
    assert all(text in out.stdout for text in shown)
    # Beside the built-ins, not instead of them.
    builtin = {"planner": "ipp", "acquisition": "coreset"}[kind]
    assert any(line.split()[:2] == [kind, builtin] for line in lines)


@pytest.mark.slow
def test_a_pipeline_runs_with_the_example_acquisition_rule(examples_env, tmp_path):
    # Every unlabelled survey cell is a candidate (14 of the 16 in mission 2), so
    # mission 2's budget of 2 is the rule's choice; mission 1's precedes any model.
    env, _ = examples_env
    config = tmp_path / "pipeline.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "world": {"name": "synthetic", "params": {"height": 256, "width": 256}},
                "segmenter": {
                    "name": "fcn",
                    "params": {"width": 0.0625, "epochs": 1, "augment": False},
                },
                "acquisition": {"name": "ranked_kcenter"},
                "missions": {
                    "count": 2,
                    "energy": 8,
                    "cell_size": 64,
                    "annotation_budget": 2,
                    "candidates": "survey",
                },
                "threads": 1,
            }
        ),
        encoding="utf-8",
    )
    out_dir = tmp_path / "run"
    out = run_python(["-m", "novelmap.cli", "run", str(config), "--out", str(out_dir), "-q"], env)
    assert out.returncode == 0, out.stderr
    records = [json.loads(line) for line in (out_dir / "metrics.jsonl").read_text().splitlines()]
    assert [(r["mission"], r["new_images"], r["labelled_images"]) for r in records] == [
        (1, 2, 2),
        (2, 2, 4),
    ]


# -- gradient_ascent, worked by hand ---------------------------------------------------


def _fly(planner, spec, gradients, max_steps=50):
    """Fly ``planner``; ``gradients`` maps a cell to its observed gradient (default none)."""
    planner.reset(spec)
    here, energy, path = spec.start, spec.energy, [spec.start]
    for _ in range(max_steps):
        nxt = planner.step(Observation(here, energy, gradient=gradients.get(here)))
        if nxt is None:
            return path
        here, energy = nxt, energy - 1
        path.append(here)
    raise AssertionError("the mission did not end")


def test_follows_the_gradient_then_comes_home_on_a_shortest_path():
    # 1 x 5 strip, home at the west end, 4 moves: a gradient pointing east sends
    # the drone out 2 cells (as far as 4 moves allow a round trip), then home.
    spec = MissionSpec(grid_shape=(1, 5), start=(0, 0), energy=4)
    east = {(0, c): (0.0, 1.0) for c in range(5)}
    assert _fly(GradientAscentPlanner(), spec, east) == [(0, 0), (0, 1), (0, 2), (0, 1), (0, 0)]


def test_move_with_the_largest_cosine_wins():
    # 3 x 3, home in the centre: a gradient (d_row, d_col) = (0.2, -1) points mostly west.
    spec = MissionSpec(grid_shape=(3, 3), start=(1, 1), energy=8)
    planner = GradientAscentPlanner()
    planner.reset(spec)
    assert planner.step(Observation((1, 1), 8, gradient=(0.2, -1.0))) == (1, 0)


def test_annotated_cells_count_as_flown():
    # The gradient points east, but the east neighbour was annotated by an earlier
    # mission: of the fresh cells, N and S (cosine 0) beat W (cosine -1), and the
    # tie between N and S goes to the mission's rng.
    annotated = np.zeros((3, 3), bool)
    annotated[1, 2] = True
    memory = MissionMemory.empty((3, 3)).copy(annotated=annotated)
    picks = set()
    for seed in range(20):
        spec = MissionSpec(
            grid_shape=(3, 3), start=(1, 1), energy=8, memory=memory,
            rng=np.random.default_rng(seed),
        )  # fmt: skip
        planner = GradientAscentPlanner()
        planner.reset(spec)
        picks.add(planner.step(Observation((1, 1), 8, gradient=(0.0, 1.0))))
    assert picks == {(0, 1), (2, 1)}
    # Without avoid_annotated the annotated neighbour is fresh again.
    planner = GradientAscentPlanner(avoid_annotated=False)
    planner.reset(MissionSpec(grid_shape=(3, 3), start=(1, 1), energy=8, memory=memory))
    assert planner.step(Observation((1, 1), 8, gradient=(0.0, 1.0))) == (1, 2)


def test_a_low_penalty_lets_the_gradient_pull_the_drone_back():
    # Home (0, 0) of a 1 x 3 strip after one move east; the gradient points west.
    # With penalty 3 the unflown east cell wins (-1 > 1 - 3); with 0.5, home (1 - 0.5) does.
    for penalty, expected in [(3.0, (0, 2)), (0.5, (0, 0))]:
        planner = GradientAscentPlanner(revisit_penalty=penalty)
        planner.reset(MissionSpec(grid_shape=(1, 3), start=(0, 0), energy=6))
        assert planner.step(Observation((0, 0), 6, gradient=(0.0, 1.0))) == (0, 1)
        assert planner.step(Observation((0, 1), 5, gradient=(0.0, -1.0))) == expected


def test_ends_at_home_when_no_move_is_affordable():
    planner = GradientAscentPlanner()
    planner.reset(MissionSpec(grid_shape=(4, 4), start=(2, 2), energy=1))
    # One move left at home: going anywhere would strand the drone.
    assert planner.step(Observation((2, 2), 1)) is None


def test_step_before_reset_and_bad_params_are_refused():
    with pytest.raises(RuntimeError, match="before reset"):
        GradientAscentPlanner().step(Observation((0, 0), 3))
    with pytest.raises(UserError) as err:
        GradientAscentPlanner(revisit_penalty=-1.5)
    assert (
        str(err.value) == "GradientAscentPlanner.revisit_penalty: expected a number >= 0, got -1.5"
    )


# -- ranked_kcenter, worked by hand -----------------------------------------------------

# One labelled vector at 0 and three candidates on a line, least confidence falling
# as they get farther: coverage and uncertainty disagree.
LINE, POOL, DOUBT = np.array([[1.0], [3.0], [4.0]]), np.zeros((1, 1)), np.array([0.6, 0.3, 0.0])


def test_coverage_alone_is_k_center_greedy():
    # 4 is farthest from 0; then 1 and 3 are both 1 from a centre: the lower index.
    assert ranked_k_center(LINE, POOL, DOUBT, 2, alpha=1.0) == [2, 0]


def test_uncertainty_alone_ranks_by_least_confidence():
    assert ranked_k_center(LINE, POOL, DOUBT, 2, alpha=0.0) == [0, 1]


def test_cardosos_alpha_moves_from_coverage_to_uncertainty():
    # Pick 1: alpha = |U| / (|U| + |L|) = 3 / 4, the coverage terms d / (1 + d) are
    # 1/2, 3/4, 4/5: scores 0.525, 0.6375, 0.6, so 3. Pick 2: alpha = 2 / 4, 1 and 4
    # are both 1 from a centre (1/2): 0.25 + 0.3 beats 0.25 + 0, so 1.
    assert ranked_k_center(LINE, POOL, DOUBT, 2) == [1, 0]


def test_without_labelled_vectors_the_medoid_comes_first():
    # Mean distances to the others: 1 -> 5/3, 3 -> 1, 4 -> 4/3; then alpha = 2 / 3.
    assert ranked_k_center(LINE, np.zeros((0, 1)), np.zeros(3), 1) == [1]
    assert ranked_k_center(LINE, np.zeros((0, 1)), np.zeros(3), 3) == [1, 0, 2]
