"""Reference arms in the summary: recognised from configs, labels to 90 % of the ceiling,
the ceiling out of the common AUC range, and the ratios to random_pool and the random
walk, worked by hand on run directories written with RunStore."""

import csv
import math

import pytest
from support_experiments import record, write_matrix, write_run

from novelmap.experiments.references import reference_of
from novelmap.experiments.summary import (
    RunData,
    common_range,
    markdown_tables,
    summarize,
    summary_rows,
    write_summary,
)

T_975_1 = 12.706204736174707  # Student t, 97.5 % quantile, 1 degree of freedom
WORLD = {"name": "synthetic", "params": {"seed": 1}}
ROLES = {"planner": None, "novelty": None, "acquisition": None}
CONTROL = {"planner": None, "novelty": None, "acquisition": "control"}
LEGACY = {"planner": None, "novelty": None}  # run.json before the acquisition role


def _config(planner="ipp", acquisition="novelty_diversity", seed=0, world=WORLD, **missions):
    config = {
        "world": world,
        "planner": {"name": planner, "params": {}},
        "missions": {"count": 3, "candidates": "flown", "annotation_budget": 2} | missions,
        "seed": seed,
    }
    if acquisition is not None:  # None: a config from before the section existed
        config["acquisition"] = {"name": acquisition, "params": {}}
    return config


def _add(runs, root, arm, seed, config, mious, labelled, roles=ROLES):
    # The arms are named so that no name gives a reference away: only configs do.
    name = f"arm={arm}__seed={seed}"
    records = [record(k + 1, m, n) for k, (m, n) in enumerate(zip(mious, labelled, strict=True))]
    write_run(root / name, config, records, roles=roles)
    runs.append((name, {"arm": arm, "seed": seed}))


SURVEY_ALL = {"count": 1, "candidates": "survey", "annotation_budget": None}
SURVEY_K = {"candidates": "survey", "annotation_budget": 2}


@pytest.fixture(scope="module")
def matrix_dir(tmp_path_factory):
    root, runs = tmp_path_factory.mktemp("references") / "m", []
    # arm, config of each seed, roles of each seed, mIoU and labelled images of each seed.
    table = [
        # The ceiling: final mIoU 0.78 and 0.82, mean 0.8; 90 % of it is 0.72.
        ("a", [_config(**SURVEY_ALL)] * 2, [ROLES] * 2, [[0.78], [0.82]], [[16]] * 2),
        # Reaches 0.72 after 4 and after 6 labels.
        (
            "b",
            [_config()] * 2,
            [ROLES] * 2,
            [[0.5, 0.72, 0.8], [0.6, 0.7, 0.75]],
            [[2, 4, 6]] * 2,
        ),
        # random_pool: by the recorded role (seed 0) and by name in a legacy run.json (seed 1).
        (
            "c",
            [_config(acquisition="random", **SURVEY_K)] * 2,
            [CONTROL, LEGACY],
            [[0.4, 0.6, 0.73]] * 2,
            [[2, 4, 6]] * 2,
        ),
        # The random walk of the default rule, from configs without the acquisition section.
        (
            "d",
            [_config("random_walk", None)] * 2,
            [LEGACY] * 2,
            [[0.3, 0.5, 0.72]] * 2,
            [[2, 4, 8]] * 2,
        ),
        (
            "e",
            [_config(acquisition="entropy")] * 2,
            [ROLES] * 2,
            [[0.5, 0.6, 0.72]] * 2,
            [[2, 4, 6]] * 2,
        ),
        (
            "f",
            [_config("random_walk", "entropy")] * 2,
            [ROLES] * 2,
            [[0.4, 0.72, 0.8]] * 2,
            [[2, 4, 6]] * 2,
        ),
        # No random walk with the margin rule: compared with the default rule's.
        ("g", [_config(acquisition="margin")], [ROLES], [[0.5, 0.6, 0.72]], [[2, 4, 6]]),
    ]
    for arm, configs, roles, mious, labelled in table:
        for seed, (config, role, m, n) in enumerate(
            zip(configs, roles, mious, labelled, strict=True)
        ):
            _add(runs, root, arm, seed, config | {"seed": seed}, m, n, role)
    write_matrix(root, runs)
    return root


def _by_label(summary):
    return {m.label: m for m in summary.methods}


def test_reference_arms_are_recognised_from_the_configs(matrix_dir):
    m = _by_label(summarize(matrix_dir))
    assert {k: v.reference for k, v in m.items()} == {
        "arm=a": "ceiling",
        "arm=b": None,
        "arm=c": "random_pool",
        "arm=d": "random_walk",
        "arm=e": None,
        "arm=f": "random_walk",
        "arm=g": None,
    }


def test_reference_of_configs_old_and_new():
    old = {"world": WORLD, "planner": {"name": "ipp"}, "missions": {"count": 3}, "seed": 0}
    assert reference_of(old) is None and reference_of({}) is None
    assert reference_of(old | {"missions": "not a mapping"}) is None
    assert reference_of(old | {"planner": {"name": "random_walk"}}) == "random_walk"
    assert reference_of(_config(**SURVEY_ALL)) == "ceiling"
    # The ceiling needs no control rule, and a random walk over the survey is no random walk.
    assert reference_of(_config("random_walk", "entropy", **SURVEY_ALL)) == "ceiling"
    pool = _config(acquisition="random", **SURVEY_K)
    assert reference_of(pool) == "random_pool"  # run.json lacks the roles: by name
    assert reference_of(pool, LEGACY) == "random_pool"  # roles without the acquisition key
    assert reference_of(pool, ROLES) is None  # a recorded role wins over the name
    assert reference_of(_config(acquisition="uniform", **SURVEY_K), CONTROL) == "random_pool"
    assert reference_of(_config(acquisition="entropy", **SURVEY_K), ROLES) is None
    assert reference_of(_config(acquisition="random"), CONTROL) is None  # flown candidates


def test_labels_to_ninety_percent_of_the_ceiling(matrix_dir):
    s = summarize(matrix_dir)
    m = _by_label(s)
    (ceiling,) = s.ceilings.values()
    assert ceiling.final_miou.mean == pytest.approx(0.8) and ceiling.target == pytest.approx(0.72)
    assert ceiling.final_miou.half_width == pytest.approx(
        T_975_1 * 0.02 * math.sqrt(2) / math.sqrt(2)
    )
    # b: 4 and 6 labels (0.72 counts as reached: 0.9 x 0.8 is 0.7200000000000001 in floats).
    assert m["arm=b"].labels_to_ceiling.mean == 5 and m["arm=b"].ceiling_reached == 2
    assert m["arm=b"].labels_to_ceiling.half_width == pytest.approx(T_975_1)
    assert m["arm=b"].ceiling_target == pytest.approx(0.72)
    expected = {"arm=a": 16, "arm=c": 6, "arm=d": 8, "arm=e": 6, "arm=f": 4, "arm=g": 6}
    assert {k: m[k].labels_to_ceiling.mean for k in expected} == expected


def test_the_ceiling_is_outside_the_common_range_and_has_no_auc(matrix_dir):
    s = summarize(matrix_dir)
    m = _by_label(s)
    # Every run but the ceiling covers 2..6 labels; with its 16 the range would be empty.
    assert s.auc_range == (2.0, 6.0)
    runs = [RunData(n, matrix_dir / n) for n in ("arm=a__seed=0", "arm=b__seed=0")]
    assert common_range(runs) is None  # what the ceiling would do to the range
    assert m["arm=a"].auc is None
    # b: (2 (0.5 + 0.72) / 2 + 2 (0.72 + 0.8) / 2) / 4 = 0.685; seed 1: 0.6875.
    assert m["arm=b"].auc.mean == pytest.approx(0.68625)
    assert m["arm=c"].auc.mean == pytest.approx(0.5825)  # (1.0 + 1.33) / 4
    # d is cut at 6 labels, half way from 0.5 (4 labels) to 0.72 (8): 0.61.
    assert m["arm=d"].auc.mean == pytest.approx((0.8 + 1.11) / 4)


def test_ratios_to_random_pool_and_the_random_walk(matrix_dir):
    m = _by_label(summarize(matrix_dir))
    b = m["arm=b"]
    assert (b.random_pool_of, b.random_walk_of) == ("arm=c", "arm=d")
    assert b.labels_vs_random_pool == pytest.approx(5 / 6)
    assert b.labels_vs_random_walk == pytest.approx(5 / 8)
    assert b.auc_vs_random_pool == pytest.approx(0.68625 / 0.5825)
    assert b.auc_vs_random_walk == pytest.approx(0.68625 / 0.4775)
    # The entropy rule against the random walk with the entropy rule; margin has none: default.
    assert m["arm=e"].random_walk_of == "arm=f" and m["arm=e"].labels_vs_random_walk == 1.5
    assert m["arm=g"].random_walk_of == "arm=d" and m["arm=g"].labels_vs_random_walk == 0.75
    assert m["arm=e"].labels_vs_random_pool == 1.0
    # References against themselves; the ceiling's labels but no AUC ratio.
    assert m["arm=c"].labels_vs_random_pool == 1.0 and m["arm=d"].auc_vs_random_walk == 1.0
    assert m["arm=a"].labels_vs_random_pool == pytest.approx(16 / 6)
    assert m["arm=a"].auc_vs_random_pool is None and m["arm=a"].auc_vs_random_walk is None


def test_reference_columns_in_the_tables_and_the_csv(matrix_dir):
    s = summarize(matrix_dir)
    text = "\n".join(markdown_tables(s))
    assert "### Against the reference arms" in text
    assert (
        "| method | reference | labels to 90 % of ceiling | vs random pool | vs random walk "
        "| AUC | AUC vs random pool | AUC vs random walk |" in text
    )
    assert "| arm=a | ceiling | 16.0 ± 0.0 | 2.67× | 2.00× | n/a | n/a | n/a |" in text
    assert "| arm=b | – | 5.0 ± 12.7 | 0.83× | 0.62× | 0.686 ± 0.016 | 1.18× | 1.44× |" in text
    assert "| arm=g | – | 6.0 | 1.00× | 0.75× |" in text
    assert "ceiling: arm=a; random pool: arm=c; random walk: arm=d, arm=f" in text
    assert '- ceiling on synthetic {"seed": 1}: final mIoU 0.800 ± 0.254 (n = 2)' in text
    assert "- compared with the random walk arm=d: arm=a, arm=b, arm=c, arm=d, arm=g" in text
    assert "- compared with the random walk arm=f: arm=e, arm=f" in text
    assert "compared with the random pool" not in text  # only one: no choice to tell
    assert "| arm=a | 16.0 ± 0.0 | – | n/a |" in text  # the data-efficiency AUC
    csv_path, md_path = write_summary(s)
    rows = {r["method"]: r for r in csv.DictReader(csv_path.open())}
    b = rows["arm=b"]
    assert (b["reference"], rows["arm=c"]["reference"], rows["arm=a"]["reference"]) == (
        "",
        "random_pool",
        "ceiling",
    )
    assert float(b["labels_to_ceiling_mean"]) == 5 and b["ceiling_reached_runs"] == "2"
    assert float(b["ceiling_target"]) == pytest.approx(0.72)
    assert float(b["labels_vs_random_pool"]) == pytest.approx(5 / 6, rel=1e-5)
    assert float(b["auc_vs_random_walk"]) == pytest.approx(0.68625 / 0.4775, rel=1e-5)
    assert (b["random_pool_method"], b["random_walk_method"]) == ("arm=c", "arm=d")
    assert rows["arm=a"]["auc_mean"] == "" and rows["arm=a"]["auc_vs_random_pool"] == ""
    assert "**Labels to 90 % of the ceiling**" in md_path.read_text()


def test_without_references_everything_is_n_a(tmp_path):
    runs = []
    _add(runs, tmp_path, "b", 0, _config(acquisition=None), [0.5, 0.72, 0.8], [2, 4, 6], LEGACY)
    write_matrix(tmp_path, runs)
    s = summarize(tmp_path)
    (m,) = s.methods
    assert m.reference is None and not m.has_ceiling and m.labels_to_ceiling is None
    assert s.ceilings == {} and (m.random_pool_of, m.random_walk_of) == (None, None)
    assert [m.labels_vs_random_pool, m.labels_vs_random_walk] == [None, None]
    assert [m.auc_vs_random_pool, m.auc_vs_random_walk] == [None, None]
    text = "\n".join(markdown_tables(s))
    assert "ceiling: none; random pool: none; random walk: none" in text
    assert "| arm=b | – | n/a | n/a | n/a | 0.685 | n/a | n/a |" in text
    (row,) = summary_rows(s)
    new = ["reference", "labels_to_ceiling_mean", "ceiling_reached_runs", "labels_vs_random_walk"]
    assert [row[k] for k in new] == ["", "", "", ""]


def test_the_ceiling_is_per_world_and_not_reached_counts_runs(tmp_path):
    other = {"name": "synthetic", "params": {"seed": 2}}
    runs = []
    _add(runs, tmp_path, "a", 0, _config(**SURVEY_ALL), [0.8], [16])
    # Only world 1 has a ceiling (0.72 to reach): b on world 1, c on world 2, d on both.
    _add(runs, tmp_path, "b", 0, _config(), [0.5, 0.72, 0.8], [2, 4, 6])
    _add(runs, tmp_path, "b", 1, _config(), [0.5, 0.6, 0.7], [2, 4, 6])  # never reaches it
    _add(runs, tmp_path, "c", 0, _config(world=other), [0.5, 0.72, 0.8], [2, 4, 6])
    for seed, world in enumerate((WORLD, other)):
        _add(runs, tmp_path, "d", seed, _config(world=world), [0.5, 0.72, 0.8], [2, 4, 6])
    write_matrix(tmp_path, runs)
    s = summarize(tmp_path)
    m = _by_label(s)
    assert list(s.ceilings.values())[0].world == 'synthetic {"seed": 1}'
    assert m["arm=b"].labels_to_ceiling is None and m["arm=b"].ceiling_reached == 1
    assert m["arm=b"].has_ceiling
    assert not m["arm=c"].has_ceiling and not m["arm=d"].has_ceiling
    text = "\n".join(markdown_tables(s))
    assert "| arm=b | – | not reached (1/2 runs) |" in text
    assert "| arm=c | – | n/a |" in text and "| arm=d | – | n/a |" in text


def test_the_figure_draws_the_ceiling_as_a_line_and_marks_the_references(matrix_dir):
    from novelmap.experiments.report import _series_of_matrix, miou_figure

    series, _, _ = _series_of_matrix(matrix_dir, 0.5, None)
    assert [s.reference for s in series][:4] == ["ceiling", None, "random_pool", "random_walk"]
    fig = miou_figure(series)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:4] == [  # two runs each: min-max whiskers (test_report_few_seeds.py)
        "ceiling (n=2, min–max)",
        "arm=b (n=2, min–max)",
        "arm=c [random pool] (n=2, min–max)",
        "arm=d [random walk] (n=2, min–max)",
    ]
    right = fig.axes[1]
    (line,) = [ln for ln in right.get_lines() if ln.get_label() == "ceiling (n=2, min–max)"]
    assert list(line.get_ydata()) == pytest.approx([0.8, 0.8]) and line.get_linestyle() == "--"
    # The line does not stretch the labelled-images axis to the ceiling's 16 labels.
    assert right.get_xlim()[1] < 16
