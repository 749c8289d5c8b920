"""Matrix files: validation, expansion with exclude/include, run names, resolving configs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_experiments import TINY_BASE, toy_registry

from novelmap.errors import UserError
from novelmap.experiments.matrix import (
    check_output,
    dry_run_lines,
    expand,
    load_matrix,
    parse_matrix,
    resolve_runs,
    run_name,
)

REGISTRY = toy_registry()


def _matrix(tmp_path, **data):
    return parse_matrix({"base": TINY_BASE, **data}, output=tmp_path / "m")


# -- validation -------------------------------------------------------------------------


def test_one_line_per_problem_in_the_matrix_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(
        "axis: {seed: [0]}\n"
        "axes:\n"
        "  planner.name: ipp\n"
        "  seed: []\n"
        "  novelty.name: [knn, knn]\n"
        "  planner..name: [ipp]\n"
        "  output.dir: [a, b]\n"
        "set: [missions.count=2]\n"
    )
    with pytest.raises(UserError) as err:
        load_matrix(path)
    assert [line.split(": ", 1)[1] for line in err.value.lines] == [
        "axis: unknown matrix key; did you mean 'axes'?",
        "axes.planner.name: expected a list of values, got 'ipp'",
        "axes.seed: expected at least one value, got []",
        "axes.novelty.name: value 'knn' appears more than once",
        "axes.planner..name: expected a dotted config path such as planner.name",
        "axes.output.dir: the matrix sets each run's output directory itself",
        "set: expected a mapping of config paths to values, got ['missions.count=2']",
    ]
    assert all(line.startswith(f"{path}: ") for line in err.value.lines)


def test_exclude_names_axes_and_their_values(tmp_path):
    with pytest.raises(UserError) as err:
        _matrix(
            tmp_path,
            axes={"planner.name": ["ipp", "small_lawnmower"], "seed": [0, 1]},
            exclude=[
                {"planer.name": "ipp"},
                {"planner.name": "ip"},
                {"planner.name": ["ipp", "oracle"]},
            ],
            set={"seed": 3},
        )
    assert err.value.lines == (
        "set.seed: also an axis; give it in one place",
        "exclude[0].planer.name: not an axis; did you mean 'planner.name'?",
        "exclude[1].planner.name: 'ip' is not a value of this axis; did you mean 'ipp'?",
        "exclude[2].planner.name: 'oracle' is not a value of this axis (values: ipp, small_lawnmower)",
    )


def test_null_keys_are_their_defaults_and_a_blank_output_is_refused(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("description:\nbase:\nset:\naxes:\nexclude:\ninclude:\noutput:\n")
    matrix = load_matrix(path)
    assert matrix.base == matrix.axes == matrix.common == {}
    assert matrix.exclude == matrix.include == []
    assert (matrix.description, matrix.output) == ("", Path("runs/m"))
    path.write_text("output: ' '\n")  # would be the working directory
    with pytest.raises(UserError) as err:
        load_matrix(path)
    assert err.value.lines == (f"{path}: output: expected a directory path, got ' '",)


def test_problems_are_listed_in_the_order_of_the_file(tmp_path):
    with pytest.raises(UserError) as err:
        parse_matrix({"output": 3, "axis": 1, "exclude": [{}], "description": 2})
    assert err.value.lines == (
        "output: expected a directory path, got 3",
        "axis: unknown matrix key; did you mean 'axes'?",
        "exclude[0]: expected a non-empty mapping of config paths to values, got {}",
        "description: expected a string, got 2",
    )


def test_base_path_is_relative_to_the_matrix_file(tmp_path):
    (tmp_path / "pipelines").mkdir()
    (tmp_path / "pipelines" / "p.yaml").write_text("seed: 7\n")
    (tmp_path / "matrices").mkdir()
    path = tmp_path / "matrices" / "paper.yaml"
    path.write_text("base: ../pipelines/p.yaml\naxes: {planner.name: [ipp]}\n")
    matrix = load_matrix(path)
    assert matrix.base == {"seed": 7}
    assert matrix.output == Path("runs/paper")  # default: runs/<file stem>
    path.write_text("base: ../pipelines/missing.yaml\n")
    with pytest.raises(UserError, match=r"base: .*missing.yaml: no such file"):
        load_matrix(path)


# -- expansion ----------------------------------------------------------------------------


def test_product_in_axis_order_first_axis_slowest(tmp_path):
    m = _matrix(tmp_path, axes={"planner.name": ["ipp", "oracle"], "seed": [0, 1]})
    assert expand(m) == [
        {"planner.name": "ipp", "seed": 0},
        {"planner.name": "ipp", "seed": 1},
        {"planner.name": "oracle", "seed": 0},
        {"planner.name": "oracle", "seed": 1},
    ]


def test_exclude_removes_every_match_and_a_list_means_any_of(tmp_path):
    m = _matrix(
        tmp_path,
        axes={
            "planner.name": ["ipp", "small_lawnmower", "big_lawnmower"],
            "novelty.name": ["knn", "flow"],
        },
        exclude=[{"planner.name": ["small_lawnmower", "big_lawnmower"], "novelty.name": "flow"}],
    )
    assert [(a["planner.name"], a["novelty.name"]) for a in expand(m)] == [
        ("ipp", "knn"),
        ("ipp", "flow"),
        ("small_lawnmower", "knn"),
        ("big_lawnmower", "knn"),
    ]


def test_exclude_matches_a_list_valued_axis_by_equality(tmp_path):
    starts = [[[0, 0]], [[1, 1], [2, 2]]]
    m = _matrix(
        tmp_path, axes={"missions.start": starts}, exclude=[{"missions.start": [[1, 1], [2, 2]]}]
    )
    assert expand(m) == [{"missions.start": [[0, 0]]}]


def test_include_extends_matching_combinations_or_adds_its_own(tmp_path):
    # The example of GitHub Actions' matrix include, in novelmap's terms.
    m = _matrix(
        tmp_path,
        axes={"planner.name": ["ipp", "oracle"], "novelty.name": ["knn", "flow"]},
        include=[
            {"planner.params.gain": 2.0},  # no axis key: extends every combination
            {"planner.params.gain": 3.0, "novelty.name": "knn"},  # overwrites what the first added
            {"planner.name": "ipp", "seed": 5},
            {"planner.name": "small_lawnmower"},  # contradicts every combination: a new one
            {
                "planner.name": "small_lawnmower",
                "novelty.name": "knn",
            },  # not merged into the new one
        ],
    )
    assert expand(m) == [
        {"planner.name": "ipp", "novelty.name": "knn", "planner.params.gain": 3.0, "seed": 5},
        {"planner.name": "ipp", "novelty.name": "flow", "planner.params.gain": 2.0, "seed": 5},
        {"planner.name": "oracle", "novelty.name": "knn", "planner.params.gain": 3.0},
        {"planner.name": "oracle", "novelty.name": "flow", "planner.params.gain": 2.0},
        {"planner.name": "small_lawnmower"},
        {"planner.name": "small_lawnmower", "novelty.name": "knn"},
    ]


def test_exclude_applies_before_include(tmp_path):
    m = _matrix(
        tmp_path,
        axes={"seed": [0, 1]},
        exclude=[{"seed": 1}],
        include=[{"seed": 1, "planner.name": "oracle"}],
    )
    assert expand(m) == [{"seed": 0}, {"seed": 1, "planner.name": "oracle"}]


def test_without_axes_the_base_is_one_run(tmp_path):
    m = _matrix(tmp_path)
    assert expand(m) == [{}]
    (run,) = resolve_runs(m, REGISTRY)
    assert run.name == run.config_hash and len(run.name) == 10


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(0, 3), min_size=1, max_size=4, unique=True),
    st.lists(
        st.sampled_from(["ipp", "oracle", "small_lawnmower"]), min_size=1, max_size=3, unique=True
    ),
    st.sets(st.integers(0, 3)),
)
def test_exclude_leaves_exactly_the_non_matching_product(seeds, planners, dropped):
    dropped = sorted(d for d in dropped if d in seeds)
    m = parse_matrix(
        {
            "axes": {"seed": seeds, "planner.name": planners},
            "exclude": [{"seed": d} for d in dropped],
        }
    )
    got = expand(m)
    assert len(got) == (len(seeds) - len(dropped)) * len(planners)
    assert all(a["seed"] not in dropped for a in got)
    assert len({json.dumps(a, sort_keys=True) for a in got}) == len(got)


# -- names ----------------------------------------------------------------------------------


def test_run_name_sorts_keys_and_is_file_system_safe():
    assert (
        run_name({"seed": 0, "planner.name": "ipp", "novelty.name": "knn"}, "3fa2c1d9e0")
        == "novelty.name=knn__planner.name=ipp__seed=0__3fa2c1d9e0"
    )
    name = run_name(
        {"missions.start": [[0, 0], [3, 3]], "world.params.path": "/data/my map__v2.tif"}, "abc"
    )
    assert name == "missions.start=0-0-3-3__world.params.path=data-my-map_v2.tif__abc"
    assert run_name({"flag": True, "x": None, "f": 0.5}, "h") == "f=0.5__flag=true__x=null__h"
    long = run_name(
        {"a": "x" * 500, "b": "y" * 500, "c": "z" * 500, "d": "w" * 500, "e": "v" * 500},
        "0123456789",
    )
    assert len(long) <= 200 and long.endswith("__0123456789")


def test_names_do_not_depend_on_axis_order(tmp_path):
    a = _matrix(tmp_path, axes={"planner.name": ["ipp", "oracle"], "seed": [0, 1]})
    b = _matrix(tmp_path, axes={"seed": [1, 0], "planner.name": ["oracle", "ipp"]})
    assert sorted(r.name for r in resolve_runs(a, REGISTRY)) == sorted(
        r.name for r in resolve_runs(b, REGISTRY)
    )


def test_names_are_stable_across_python_sessions(tmp_path):
    m = _matrix(tmp_path, axes={"planner.name": ["ipp", "oracle"], "novelty.name": ["knn", "flow"]})
    here = [r.name for r in resolve_runs(m, REGISTRY)]
    script = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "from support_experiments import TINY_BASE, toy_registry\n"
        "from novelmap.experiments.matrix import parse_matrix, resolve_runs\n"
        "m = parse_matrix({'base': TINY_BASE, 'axes': {'novelty.name': ['flow', 'knn'], "
        "'planner.name': ['oracle', 'ipp']}}, output='x')\n"
        "print(' '.join(sorted(r.name for r in resolve_runs(m, toy_registry()))))\n"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", script, str(Path(__file__).parent)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.split() == sorted(here)


def test_the_hash_is_the_resolved_config_hash(tmp_path):
    m = _matrix(tmp_path, axes={"seed": [0]})
    (run,) = resolve_runs(m, REGISTRY)
    # Defaults are filled in, so spelling one out changes nothing.
    m2 = _matrix(
        tmp_path, axes={"seed": [0]}, set={"planner.name": "ipp", "planner.params.gain": 1.0}
    )
    assert resolve_runs(m2, REGISTRY)[0].config_hash == run.config_hash
    assert run.name.endswith("__" + run.config_hash)
    assert run.config["output"]["dir"] == str(tmp_path / "m" / run.name)


# -- resolving ---------------------------------------------------------------------------------


def test_every_config_is_validated_before_running_and_shared_problems_are_grouped(tmp_path):
    m = _matrix(
        tmp_path,
        axes={"planner.name": ["ipp", "ipx"], "seed": [0, 1, 2]},
        set={"novelty.name": "knnn"},
    )
    with pytest.raises(UserError) as err:
        resolve_runs(m, REGISTRY)
    assert err.value.lines == (
        "novelty.name: unknown novelty plugin 'knnn'; did you mean 'knn'? "
        "(registered: flow, knn, random, softmax) (6 runs, e.g. planner.name=ipp__seed=0)",
        "planner.name: unknown planner plugin 'ipx'; did you mean 'ipp'? "
        "(registered: big_lawnmower, ipp, oracle, small_lawnmower) (3 runs, e.g. planner.name=ipx__seed=0)",
    )


def test_an_axis_into_a_scalar_is_an_error(tmp_path):
    m = parse_matrix({"base": {"seed": 0}, "axes": {"seed.value": [1]}}, output=tmp_path)
    with pytest.raises(
        UserError, match=r"^seed.value: 'seed' is not a section \(run seed.value=1\)$"
    ):
        resolve_runs(m, REGISTRY)


def test_duplicate_configs_are_refused(tmp_path):
    m = _matrix(tmp_path, axes={"planner.params.gain": [1, 1.0]}, set={"planner.name": "ipp"})
    with pytest.raises(UserError, match="resolve to the same config"):
        resolve_runs(m, REGISTRY)


def test_an_existing_matrix_directory_needs_resume(tmp_path):
    m = _matrix(tmp_path, axes={"seed": [0]})
    check_output(m, resume=False)  # nothing there yet
    (m.output).mkdir()
    (m.output / "matrix.json").write_text("{}")
    with pytest.raises(UserError, match="already holds matrix results; pass --resume"):
        check_output(m, resume=False)
    check_output(m, resume=True)


def test_dry_run_lists_every_run_directory(tmp_path):
    m = _matrix(tmp_path, axes={"seed": [0, 1]})
    runs = resolve_runs(m, REGISTRY)
    lines = dry_run_lines(runs)
    assert lines == [f"{r.run_dir}  [would run]" for r in runs]
    assert not m.output.exists()  # a dry run writes nothing


# -- the example matrices ------------------------------------------------------------------

EXAMPLES = Path(__file__).parent.parent / "examples" / "matrices"


# Every committed matrix, with its run count and directory (two write into the matrix
# they extend).
EXAMPLE_COUNTS = {
    "ablation": 40,
    "ablation-3seeds": 24,
    "budget": 25,
    "global": 21,
    "default-5seeds": 5,
    "dubai-diagnosis": 18,
    "dubai-memory": 51,
    "dubai-memory-core": 33,
    "dubai-pretrain": 27,
    "dubai-control": 10,
    "calibration": 15,
    "memory": 85,
    "paper": 15,
    "paper-3seeds": 9,
    "pretrain": 40,
    "stability": 30,
    "stability-hard": 10,
    "stability-random": 10,
    "labels": 100,
    "labels-ceiling": 5,
    "labels-ceiling-dubai1": 1,
    "labels-ceiling-dubai4": 1,
    "labels-ceiling-dubai5": 1,
    "labels-frozen-dubai1": 6,
    "labels-frozen-conv5-dubai1": 6,
    "labels-core": 25,
    "labels-core-dubai1": 25,
    "labels-core-dubai4": 25,
    "labels-core-dubai5": 25,
    "labels-oracle": 30,
    "labels-plan-on": 10,
    "labels-dubai1": 100,
    "labels-dubai4": 100,
    "labels-dubai5": 100,
}
EXAMPLE_OUTPUTS = {
    "ablation-3seeds": "runs/ablation",
    "paper-3seeds": "runs/paper",
    # The core arms write into the full matrices' directories, sharing their runs.
    "labels-core": "runs/labels",
    "labels-core-dubai1": "runs/labels-dubai1",
    "labels-core-dubai4": "runs/labels-dubai4",
    "labels-core-dubai5": "runs/labels-dubai5",
    "labels-oracle": "runs/labels",
}


def test_every_example_matrix_is_listed():
    assert sorted(p.stem for p in EXAMPLES.glob("*.yaml")) == sorted(EXAMPLE_COUNTS)


@pytest.mark.parametrize(("name", "count"), sorted(EXAMPLE_COUNTS.items()))
def test_example_matrices_expand(name, count):
    matrix = load_matrix(EXAMPLES / f"{name}.yaml")
    assert len(expand(matrix)) == count
    assert matrix.output == Path(EXAMPLE_OUTPUTS.get(name, f"runs/{name}"))
    assert matrix.description


@pytest.mark.parametrize(
    ("part", "world", "runs"),
    [("-core", "", 25), ("-core", "-dubai1", 25), ("-core", "-dubai4", 25)]
    + [("-core", "-dubai5", 25), ("-oracle", "", 30)]
    + [("-ceiling", w, 1) for w in ("-dubai1", "-dubai4", "-dubai5")],
)
def test_the_core_labels_runs_are_runs_of_the_full_matrix(part, world, runs):
    # The same base and settings and a subset of the assignments: the same run names
    # and config hashes, so either matrix resumes the other's runs.
    core, full = (load_matrix(EXAMPLES / f"labels{kind}{world}.yaml") for kind in (part, ""))
    assert core.base == full.base
    # The core arms write into the full matrix's directory; a ceiling into one of its own.
    assert (core.output == full.output) == (part != "-ceiling")
    key = lambda a: json.dumps(a, sort_keys=True)  # noqa: E731
    assignments = {key(a) for a in expand(core)}
    assert len(assignments) == runs and assignments <= {key(a) for a in expand(full)}


# The Dubai matrices need the assembled tiles (examples/dubai/), which tests do not have.
@pytest.mark.parametrize(
    "name",
    [
        "paper",
        "ablation",
        "memory",
        "budget",
        "pretrain",
        "stability",
        "stability-hard",
        "stability-random",
        "labels",
        "labels-plan-on",
    ],
)
def test_example_matrices_validate_with_the_built_in_plugins(name):
    from novelmap.registry import get_registry

    registry = get_registry()
    if not registry.names("world"):
        pytest.skip("the built-in worlds are not registered yet")
    matrix = load_matrix(EXAMPLES / f"{name}.yaml")
    runs = resolve_runs(matrix, registry)
    assert len({r.config_hash for r in runs}) == len(runs) == len(expand(matrix))
