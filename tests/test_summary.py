"""Statistics over seeds, worked by hand on a fake matrix directory written with RunStore."""

import csv
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_experiments import record, write_matrix, write_run

from novelmap.errors import UserError
from novelmap.experiments.stability import forgotten_classes, worst_drop
from novelmap.experiments.summary import (
    class_balance,
    images_to_target,
    markdown_tables,
    mean_interval,
    mean_over_range,
    summarize,
    summary_rows,
    write_summary,
)

T_975_2 = 4.302652729911275  # Student t, 97.5 % quantile, 2 degrees of freedom (tables)
T_975_1 = 12.706204736174707  # the same, 1 degree of freedom
# Novelty of the 2 x 2 cells after missions 1 and 2, and the beta of each model:
# after mission 1 the high cells are (0, 0) and (1, 0); after mission 2 only (0, 1).
NOVELTY = [np.array([[0.9, 0.1], [0.8, 0.2]]), np.array([[0.1, 0.7], [0.2, 0.6]]), np.zeros((2, 2))]
BETAS = [0.5, 0.65, 0.5]


def _config(planner, seed):
    return {
        "world": {"name": "toy", "params": {}},
        "planner": {"name": planner, "params": {}},
        "seed": seed,
    }


def _records(mious, labelled, pixels=None, planner="ipp", revisited=None):
    records = [
        record(k + 1, m, n, beta=b, pixels=pixels, planner=planner)
        for k, (m, n, b) in enumerate(zip(mious, labelled, BETAS, strict=False))
    ]
    for rec, v in zip(records, revisited or [], strict=False):
        rec["revisited_cells"] = v
    return records


def _add(
    runs,
    root,
    planner,
    seed,
    mious,
    labelled,
    collected=None,
    novelty=True,
    pixels=None,
    complete=True,
    revisited=None,
):
    name = f"planner.name={planner}__seed={seed}"
    collected = collected or [[(0, 0)], [], []]
    write_run(
        root / name,
        _config(planner, seed),
        _records(mious, labelled, pixels, planner, revisited),
        collected=collected,
        cell_novelty=NOVELTY if novelty else None,
        complete=complete,
    )
    runs.append((name, {"planner.name": planner, "seed": seed}))


@pytest.fixture(scope="module")
def matrix_dir(tmp_path_factory):
    # Written once: the tests only read it (and one writes the summary files).
    root, runs = tmp_path_factory.mktemp("summary") / "m", []
    mixed = {"pixels": {"water": 1, "grass": 1, "tree": 2}}
    trees = {"pixels": {"water": 0, "grass": 0, "tree": 5}}
    swept = [[(0, 0)], [(1, 1)], [(1, 1)]]  # the cells each lawnmower mission collects
    # planner, seed, mIoU and labelled images after each mission, cells collected, options
    table = [
        ("ipp", 0, [0.3, 0.5, 0.6], [10, 20, 30], [[(0, 0)], [(0, 0), (0, 1)], [(1, 1)]], mixed),
        ("ipp", 1, [0.4, 0.6, 0.7], [10, 20, 30], [[(1, 1)], [(0, 0), (1, 0)], [(0, 1)]], mixed),
        ("ipp", 2, [0.2, 0.4, 0.5], [10, 20, 30], [[(0, 0)], [(1, 1)], [(0, 1)]], mixed),
        ("ipp", 3, [0.9], [10], None, {"complete": False}),  # interrupted: left out
        ("small_lawnmower", 0, [0.3, 0.4, 0.5], [10, 20, 40], swept, trees),
        ("oracle", 0, [0.5, 0.7, 0.8], [10, 20, 30], [[(0, 0)], [(0, 0), (1, 0)], [(0, 1)]], {}),
        ("small_lawnmower", 1, [0.3, 0.4, 0.5], [10, 20, 40], swept, trees),
        ("oracle", 1, [0.5, 0.7, 0.8], [10, 20, 30], [[(0, 0)], [(0, 0), (1, 0)], [(0, 1)]], {}),
        ("big_lawnmower", 0, [0.2, 0.3, 0.55], [10, 20, 30], None, {"novelty": False}),
    ]
    for *run, options in table:
        _add(runs, root, *run, **options)
    write_matrix(root, runs, description="hand-made")
    return root


def _by_label(summary):
    return {m.label: m for m in summary.methods}


def test_mean_interval_is_student_t():
    v = mean_interval([0.5, 0.6, 0.4])
    half = T_975_2 * 0.1 / math.sqrt(3)
    assert (v.mean, v.n) == (pytest.approx(0.5), 3)
    assert v.low == pytest.approx(0.5 - half) and v.high == pytest.approx(0.5 + half)
    one = mean_interval([0.7, None, math.nan])
    assert (one.mean, one.low, one.high, one.n) == (0.7, None, None, 1)
    assert mean_interval([]) is None


def test_mious_per_mission_pool_the_complete_runs_of_a_method(matrix_dir):
    s = summarize(matrix_dir)
    ipp = _by_label(s)["planner=ipp"]
    assert [m.label for m in s.methods] == [
        "planner=ipp",
        "planner=small_lawnmower",
        "planner=oracle",
        "planner=big_lawnmower",
    ]
    assert ipp.n_runs == 3 and ipp.incomplete == ["planner.name=ipp__seed=3"]
    assert [round(m.mean, 9) for m in ipp.miou] == [0.3, 0.5, 0.6]
    assert ipp.miou[1].half_width == pytest.approx(T_975_2 * 0.1 / math.sqrt(3))
    assert [m.mean for m in ipp.labelled] == [10, 20, 30]
    lawn = _by_label(s)["planner=small_lawnmower"]
    assert lawn.miou[0].half_width == pytest.approx(0.0)  # identical seeds: a zero-width interval
    assert s.replicate_keys == ["seed"] and s.missions == 3


def test_images_to_target_and_the_best_lawnmower(matrix_dir):
    assert images_to_target(_records([0.2, 0.49, 0.5], [1, 2, 3]), 0.5) == 3
    assert images_to_target(_records([0.2, 0.3], [1, 2]), 0.5) is None
    s = summarize(matrix_dir, target=0.5)
    m = _by_label(s)
    # ipp: 20, 20 and 30 images; mean 23.33, s = 5.7735.
    assert m["planner=ipp"].images_to_target.mean == pytest.approx(70 / 3)
    assert m["planner=ipp"].images_to_target.half_width == pytest.approx(
        T_975_2 * math.sqrt(100 / 3) / math.sqrt(3)
    )
    assert m["planner=small_lawnmower"].images_to_target.mean == 40
    assert m["planner=big_lawnmower"].images_to_target.n == 1
    # The best lawnmower is the big one (30 images).
    assert m["planner=ipp"].vs_best_lawnmower == pytest.approx(70 / 90)
    assert m["planner=small_lawnmower"].vs_best_lawnmower == pytest.approx(4 / 3)
    assert m["planner=big_lawnmower"].vs_best_lawnmower == 1.0
    high = summarize(matrix_dir, target=0.65)
    ipp = _by_label(high)["planner=ipp"]
    assert ipp.images_to_target is None and ipp.reached == 1  # only seed 1 gets to 0.7
    assert _by_label(high)["planner=small_lawnmower"].vs_best_lawnmower is None


def test_baseline_and_oracle_are_roles_not_names(tmp_path):
    """A third-party sweep that declares ``role = "baseline"`` is the baseline, and
    a planner named like a lawnmower that declares no role is not one."""
    runs = []
    for name, role, mious in [
        ("zigzag", "baseline", [0.3, 0.5, 0.6]),  # 20 images to 0.5
        ("lawnmower_lookalike", None, [0.5, 0.6, 0.7]),  # 10 images, but no baseline
        ("ipp", None, [0.2, 0.4, 0.5]),  # 30 images
        ("my_oracle", "oracle", [0.5, 0.7, 0.8]),
    ]:
        run = f"planner.name={name}__seed=0"
        write_run(
            tmp_path / run,
            _config(name, 0),
            _records(mious, [10, 20, 30], planner=name),
            collected=[[(0, 0)], [(1, 0)], [(0, 1)]],
            cell_novelty=NOVELTY,
            roles={"planner": role, "novelty": None},
        )
        runs.append((run, {"planner.name": name, "seed": 0}))
    write_matrix(tmp_path, runs)
    m = _by_label(summarize(tmp_path, target=0.5))
    assert m["planner=zigzag"].is_lawnmower and not m["planner=lawnmower_lookalike"].is_lawnmower
    assert m["planner=ipp"].vs_best_lawnmower == pytest.approx(30 / 20)
    assert m["planner=my_oracle"].is_oracle
    assert m["planner=ipp"].catch_vs_oracle is not None  # paired with my_oracle


def test_runs_without_recorded_roles_fall_back_to_the_built_in_names(matrix_dir):
    m = _by_label(summarize(matrix_dir, target=0.5))
    assert m["planner=big_lawnmower"].is_lawnmower and m["planner=small_lawnmower"].is_lawnmower
    assert m["planner=oracle"].is_oracle and not m["planner=ipp"].is_lawnmower


def test_auc_over_the_common_range_of_labelled_images(matrix_dir):
    s = summarize(matrix_dir)
    assert s.auc_range == (10.0, 30.0)  # every run covers 10..30; the small lawnmower reaches 40
    m = _by_label(s)
    # ipp seeds: (10 * 0.4 + 10 * 0.55) / 20 = 0.475, then 0.575 and 0.375.
    assert m["planner=ipp"].auc.mean == pytest.approx(0.475)
    # small lawnmower cut at 30: (10 * 0.35 + 10 * (0.4 + 0.45) / 2) / 20
    assert m["planner=small_lawnmower"].auc.mean == pytest.approx(0.3875)


def test_mean_over_range_by_hand():
    assert mean_over_range([10, 20, 30], [0.2, 0.4, 0.5], 10, 30) == pytest.approx(0.375)
    assert mean_over_range([10, 20, 30], [0.2, 0.4, 0.5], 15, 25) == pytest.approx(
        (0.3 + 0.4) / 4 + (0.4 + 0.45) / 4
    )
    # A mission that labelled nothing new is a vertical step, which has no area.
    assert mean_over_range([0, 10, 10, 20], [0.0, 0.5, 0.7, 0.7], 0, 20) == pytest.approx(
        (2.5 + 7) / 20
    )
    with pytest.raises(ValueError):
        mean_over_range([0, 1], [0, 1], 1, 1)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 5), st.floats(0, 1)), min_size=2, max_size=8),
    st.floats(0, 1),
    st.floats(0, 1),
)
def test_mean_over_range_lies_between_the_curve_extremes(steps, a, b):
    x = np.cumsum([s for s, _ in steps]).astype(float)
    y = [v for _, v in steps]
    if x[-1] == x[0]:
        return
    low, high = sorted((x[0] + a * (x[-1] - x[0]), x[0] + b * (x[-1] - x[0])))
    if high - low < 1e-9:
        return
    value = mean_over_range(x, y, low, high)
    assert min(y) - 1e-9 <= value <= max(y) + 1e-9
    # A constant curve has that constant as its mean.
    assert mean_over_range(x, [0.3] * len(x), low, high) == pytest.approx(0.3)


def test_high_novelty_cells_caught_and_relative_to_the_oracle(matrix_dir):
    m = _by_label(summarize(matrix_dir))
    # ipp: seed 0 catches 1 + 0 of 2 + 1, seed 1 all 3, seed 2 0 + 1.
    assert m["planner=ipp"].catch_rate.mean == pytest.approx((1 / 3 + 1 + 1 / 3) / 3)
    assert m["planner=oracle"].catch_rate.mean == 1.0
    # Only seeds 0 and 1 have an oracle run with the same config.
    assert m["planner=ipp"].catch_vs_oracle.mean == pytest.approx((1 / 3 + 1) / 2)
    assert m["planner=ipp"].catch_vs_oracle.n == 2
    assert m["planner=small_lawnmower"].catch_rate.mean == 0.0
    assert m["planner=big_lawnmower"].catch_rate is None  # stored no novelty maps


def test_catch_ratio_table_pairs_runs_and_states_the_goal(matrix_dir):
    s = summarize(matrix_dir)
    text = "\n".join(markdown_tables(s))
    assert (
        "| method | caught | vs oracle (catch ratio) | runs paired | catch ratio ≥ 0.70 |" in text
    )
    # ipp: ratios 1/3 and 1 (seeds 0 and 1), mean 0.667 < 0.70; t(1) = 12.706, s = 0.471.
    assert "| planner=ipp | 55.6 ± 95.6 % | 0.67 ± 4.24 | 2 | no |" in text
    assert "| planner=small_lawnmower | 0.0 ± 0.0 % | 0.00 ± 0.00 | 2 | no |" in text
    assert "| planner=oracle | 100.0 ± 0.0 % | 1 (oracle) | 2 | – |" in text
    assert "| planner=big_lawnmower | – | – | 0 | – |" in text  # no novelty maps
    assert "| images to mIoU ≥ 0.5 |" in text
    rows = {r["method"]: r for r in summary_rows(s)}
    assert rows["planner=ipp"]["catch_pairs"] == 2
    assert rows["planner=ipp"]["caught_vs_oracle_mean"] == pytest.approx(2 / 3)


def test_cells_re_flown_per_mission_and_n_a_for_older_records(tmp_path):
    runs = []
    _add(runs, tmp_path, "ipp", 0, [0.3, 0.5, 0.6], [10, 20, 30], revisited=[0, 3, 5])
    _add(runs, tmp_path, "ipp", 1, [0.3, 0.5, 0.6], [10, 20, 30], revisited=[0, 1, 2])
    _add(runs, tmp_path, "small_lawnmower", 0, [0.3, 0.4, 0.5], [10, 20, 30])  # older records
    _add(runs, tmp_path, "big_lawnmower", 0, [0.3, 0.4, 0.5], [10, 20, 30], revisited=[0, 4])
    write_matrix(tmp_path, runs)
    s = summarize(tmp_path)
    m = _by_label(s)
    ipp = m["planner=ipp"]
    assert [v.mean for v in ipp.revisited] == [0, 2, 3.5]
    assert ipp.revisited[1].half_width == pytest.approx(T_975_1 * math.sqrt(2) / math.sqrt(2))
    assert ipp.revisited_total.mean == pytest.approx(5.5)  # 8 and 3
    assert m["planner=small_lawnmower"].revisited == [None, None, None]
    assert m["planner=small_lawnmower"].revisited_total is None
    # A run whose last record lacks the field has no total.
    big = m["planner=big_lawnmower"]
    assert [None if v is None else v.mean for v in big.revisited] == [0, 4, None]
    assert big.revisited_total is None
    csv_path, md_path = write_summary(s)
    rows = {r["method"]: r for r in csv.DictReader(csv_path.open())}
    assert float(rows["planner=ipp"]["revisited_m3_mean"]) == 3.5
    assert float(rows["planner=ipp"]["revisited_total_mean"]) == 5.5
    assert rows["planner=small_lawnmower"]["revisited_m2_mean"] == ""
    text = md_path.read_text()
    assert "### Cells re-flown" in text
    assert "| planner=ipp | 2 | 0.0 ± 0.0 | 2.0 ± 12.7 | 3.5 ± 19.1 | 5.5 ± 31.8 |" in text
    assert "| planner=small_lawnmower | 1 | n/a | n/a | n/a | n/a |" in text
    assert "| planner=big_lawnmower | 1 | 0.0 | 4.0 | n/a | n/a |" in text
    assert "**Cells re-flown**" in text and "least 70 % (0.70)" in text


def _iou_records(ious):
    """One record per mission with these per-class IoUs (mIoU 0.5, 10 images a mission)."""
    return [record(k + 1, 0.5, 10 * (k + 1)) | {"iou": iou} for k, iou in enumerate(ious)]


def test_forgotten_classes_and_worst_drop_by_hand():
    # water: 0.1, 0.6, 0.2, 0.7, 0.15: learnt at mission 2, forgotten at 3 (and again at 5).
    # grass: 0.9, NaN (skipped), 0.3: a fall of 0.6 from its best, not below 0.25.
    water = [0.1, 0.6, 0.2, 0.7, 0.15]
    grass = [0.9, math.nan, 0.3, 0.3, 0.3]
    records = _iou_records([{"water": w, "grass": g} for w, g in zip(water, grass, strict=True)])
    assert forgotten_classes(records) == {"water": 3}
    assert worst_drop(records) == pytest.approx(0.6)  # grass 0.9 -> 0.3 (water: 0.7 -> 0.15)
    # A null IoU (NaN as written) or one below 0.25 at the first mission: nothing forgotten.
    records = _iou_records([{"tree": 0.1}, {"tree": None}, {}])
    assert forgotten_classes(records) == {} and worst_drop(records) == 0.0
    assert worst_drop([record(1, 0.5, 10)]) is None  # no per-class IoU: undefined


def test_forgotten_classes_and_worst_drop_per_method(tmp_path):
    runs = []
    # ipp seed 0: water 0.1, 0.6, 0.2, 0.7, forgotten at mission 3 and counted once;
    # worst drop 0.4 (0.6 -> 0.2). The null grass IoU of mission 2 is skipped: grass
    # rises 0.3 -> 0.3 -> 0.5 and never drops. Seed 1 never drops.
    ious = {
        0: [
            {"water": 0.1, "grass": 0.3},
            {"water": 0.6, "grass": None},
            {"water": 0.2, "grass": 0.3},
            {"water": 0.7, "grass": 0.5},
        ],
        1: [{"water": v, "grass": v} for v in (0.2, 0.4, 0.6, 0.8)],
    }
    for seed in (0, 1):
        name = f"planner.name=ipp__seed={seed}"
        records = _iou_records(ious[seed])
        write_run(tmp_path / name, _config("ipp", seed), records)
        runs.append((name, {"planner.name": "ipp", "seed": seed}))
    _add(runs, tmp_path, "small_lawnmower", 0, [0.3, 0.4, 0.5], [10, 20, 30])  # no "iou"
    write_matrix(tmp_path, runs)
    s = summarize(tmp_path)
    ipp, lawn = _by_label(s)["planner=ipp"], _by_label(s)["planner=small_lawnmower"]
    assert (ipp.iou_runs, ipp.forgotten_runs, ipp.forgotten_classes) == (2, 1, 1)
    # Worst drops 0.4 and 0: mean 0.2, s = 0.2828, t(1) = 12.706.
    assert ipp.worst_drop.mean == pytest.approx(0.2)
    assert ipp.worst_drop.half_width == pytest.approx(T_975_1 * math.sqrt(0.08) / math.sqrt(2))
    assert lawn.iou_runs == 0 and lawn.worst_drop is None
    csv_path, md_path = write_summary(s)
    rows = {r["method"]: r for r in csv.DictReader(csv_path.open())}
    assert (rows["planner=ipp"]["forgotten_runs"], rows["planner=ipp"]["forgotten_classes"]) == (
        "1",
        "1",
    )
    assert float(rows["planner=ipp"]["worst_drop_mean"]) == pytest.approx(0.2)
    assert float(rows["planner=ipp"]["worst_drop_ci_high"]) == pytest.approx(
        0.2 + T_975_1 * math.sqrt(0.08) / math.sqrt(2), rel=1e-5
    )
    small = rows["planner=small_lawnmower"]
    assert [small[k] for k in ("forgotten_runs", "forgotten_classes", "worst_drop_mean")] == [
        "",
        "",
        "",
    ]
    text = md_path.read_text()
    assert "| method | n | forgotten | worst drop |" in text
    assert "| planner=ipp | 2 | 1 of 2 runs, 1 class | 0.20 ± 2.54 |" in text
    assert "| planner=small_lawnmower | 1 | n/a | n/a |" in text
    assert "below 0.25 after reaching 0.5" in text and "**Worst drop**" in text


def test_without_an_oracle_the_summary_says_so(tmp_path):
    runs = []
    _add(runs, tmp_path, "ipp", 0, [0.3, 0.5, 0.6], [10, 20, 30], [[(0, 0)], [(0, 0)], [(1, 1)]])
    write_matrix(tmp_path, runs)
    s = summarize(tmp_path)
    assert s.methods[0].catch_vs_oracle is None and s.methods[0].catch_rate.mean == pytest.approx(
        1 / 3
    )
    assert "no oracle run in the matrix" in s.notes[0]
    write_summary(s)
    assert "Note: no oracle run in the matrix" in (tmp_path / "summary.md").read_text()


def test_class_balance_of_the_final_pool(matrix_dir):
    shares, entropy = class_balance([record(1, 0.5, 1, pixels={"water": 1, "grass": 1, "tree": 2})])
    assert shares == {"water": 0.25, "grass": 0.25, "tree": 0.5}
    assert entropy == pytest.approx(1.5 * math.log(2) / math.log(3))
    m = _by_label(summarize(matrix_dir))
    assert m["planner=small_lawnmower"].class_entropy.mean == 0.0
    assert m["planner=small_lawnmower"].class_share["tree"].mean == 1.0
    assert m["planner=ipp"].class_share["water"].mean == 0.25


def test_summary_files(matrix_dir):
    csv_path, md_path = write_summary(summarize(matrix_dir))
    rows = list(csv.DictReader(csv_path.open()))
    assert [r["method"] for r in rows] == [
        "planner=ipp",
        "planner=small_lawnmower",
        "planner=oracle",
        "planner=big_lawnmower",
    ]
    ipp = rows[0]
    assert (ipp["planner.name"], ipp["n_runs"], ipp["n_incomplete"]) == ("ipp", "3", "1")
    assert float(ipp["miou_m2_mean"]) == pytest.approx(0.5)
    assert float(ipp["miou_m2_ci_high"]) == pytest.approx(
        0.5 + T_975_2 * 0.1 / math.sqrt(3), rel=1e-5
    )
    assert rows[3]["miou_m1_ci_low"] == ""  # one run: no interval
    assert float(ipp["share_tree"]) == 0.5
    text = md_path.read_text()
    assert "hand-made" in text and "Left out, not complete (1): planner.name=ipp__seed=3" in text
    assert (
        "| planner=ipp | 3 | 0.300 ± 0.248 (10) | 0.500 ± 0.248 (20) | 0.600 ± 0.248 (30) |" in text
    )
    assert "| planner=big_lawnmower | 23.3" not in text
    assert "| planner=ipp | 23.3 ± 14.3 | 0.78× | 0.475 ± 0.248 |" in text
    assert "| planner=oracle | 100.0 ± 0.0 % | 1 (oracle) |" in text
    assert "| images to mIoU ≥ 0.5 |" in text and "AUC (10–30 images)" in text
    assert "### Definitions" in text


def test_summarize_needs_a_matrix_with_complete_runs(tmp_path):
    with pytest.raises(UserError, match="no matrix.json; expected a matrix directory"):
        summarize(tmp_path)
    write_matrix(tmp_path, [])
    with pytest.raises(UserError, match="no complete run to summarize yet"):
        summarize(tmp_path)
    with pytest.raises(UserError, match="--target: expected an mIoU between 0 and 1, got 1.5"):
        summarize(tmp_path, target=1.5)


def test_a_matrix_under_way_names_ten_runs_left_out_and_counts_the_rest(matrix_dir):
    import dataclasses

    from novelmap.experiments.summary import MAX_LISTED, summary_markdown

    summary = summarize(matrix_dir)
    names = [f"planner.name=ipp__seed={i}" for i in range(25)]
    methods = [dataclasses.replace(summary.methods[0], incomplete=names)]
    methods += [dataclasses.replace(m, incomplete=[]) for m in summary.methods[1:]]
    text = summary_markdown(dataclasses.replace(summary, methods=methods))
    [line] = [x for x in text.splitlines() if x.startswith("Left out, not complete")]
    assert line.startswith("Left out, not complete (25): planner.name=ipp__seed=0, ")
    assert f"seed={MAX_LISTED - 1}, and 15 more" in line and f"seed={MAX_LISTED}," not in line


def test_an_arm_with_an_overview_pairs_with_the_oracle_flying_the_same_battery():
    from types import SimpleNamespace

    from novelmap.config import load_config
    from novelmap.experiments.summary import _config_without_planner

    def key(*overrides):
        return _config_without_planner(SimpleNamespace(config=load_config({}, overrides).to_dict()))

    oracle = key("planner.name=oracle")
    assert key("planner.name=tour", "missions.overview={altitude: 12}") == oracle
    assert key("planner.name=tour", "missions.energy=50") != oracle
