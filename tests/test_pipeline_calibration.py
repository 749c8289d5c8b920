"""A calibration map of another size than the survey gets its own grid, and calibrates."""

import json

import numpy as np
import scipy.io
from support_worlds import rit18_arrays, write_png

from novelmap.geo.grid import Grid
from novelmap.mission.calibration import novelty_thresholds
from novelmap.mission.run import run_pipeline
from novelmap_novelty_random.estimator import RandomNovelty


def _pair(tmp_path, name, height, width, seed):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    labels = (np.arange(width)[None, :] * 2 // width + np.zeros((height, 1), int)).astype(np.uint8)
    write_png(tmp_path / f"{name}.png", image)
    write_png(tmp_path / f"{name}_labels.png", labels)
    return str(tmp_path / f"{name}.png"), str(tmp_path / f"{name}_labels.png")


def _with_calibration_map(tmp_path) -> dict:
    """A 4 x 4-cell survey and a 2 x 5-cell calibration map, the random field's novelty."""
    image, labels = _pair(tmp_path, "survey", 256, 256, 0)
    calib_image, calib_labels = _pair(tmp_path, "calib", 128, 320, 1)
    return {
        "world": {
            "name": "orthomosaic",
            "params": {
                "image": image,
                "labels": labels,
                "class_names": ["left", "right"],
                "calibration_image": calib_image,
                "calibration_labels": calib_labels,
            },
        },
        "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
        "novelty": {"name": "random", "params": {"seed": 3, "length_scale": 0.5}},
        "missions": {"count": 1, "energy": 6, "cell_size": 64},
        "threads": 1,
    }


def test_a_differently_sized_calibration_map_sets_alpha_and_beta(tmp_path):
    config = {**_with_calibration_map(tmp_path), "evaluation": {"quantiles": [0.2, 0.9]}}
    record = run_pipeline(config, out=tmp_path / "run").records[0]
    assert record["calibration"] == "calibration map (320 x 128 px, 5 x 2 cells)"
    # The same field scored on the calibration map's own 2 x 5 grid gives the thresholds.
    est = RandomNovelty(seed=3, length_scale=0.5)
    est.prepare((4, 4))  # the survey grid's shape, as the pipeline prepares it
    est.fit(None, None, seed=0)
    cells = list(Grid(2, 5, 64).cells())
    heat = est.score(np.zeros((len(cells), 64, 64, 3), np.float32), cells)
    expected = novelty_thresholds(heat.mean(axis=(1, 2)), (0.2, 0.9))
    assert (record["alpha"], record["beta"]) == expected
    survey = est.score(np.zeros((16, 64, 64, 3), np.float32), list(Grid(4, 4, 64).cells()))
    assert expected != novelty_thresholds(survey.mean(axis=(1, 2)), (0.2, 0.9))


def test_rit18_flights_of_different_sizes_calibrate_on_their_own_grid(tmp_path):
    # As in RIT-18 itself, the two flights differ in size (here 192 x 256 and 256 x 128 px).
    train_data, train_labels = rit18_arrays((192, 256), 0)
    val_data, val_labels = rit18_arrays((256, 128), 1)
    path = tmp_path / "flights.mat"
    scipy.io.savemat(
        str(path),
        {
            "train_data": train_data,
            "train_labels": train_labels,
            "val_data": val_data,
            "val_labels": val_labels,
        },
    )
    config = {
        "world": {"name": "rit18", "params": {"path": str(path), "bands": [1, 2, 3]}},
        "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
        "novelty": {"name": "random", "params": {"length_scale": 0.5}},
        "missions": {"count": 1, "energy": 4, "cell_size": 64},
        "threads": 1,
    }
    record = run_pipeline(config, out=tmp_path / "run").records[0]
    assert record["calibration"] == "calibration map (128 x 256 px, 2 x 4 cells)"
    est = RandomNovelty(length_scale=0.5)
    est.prepare((3, 4))
    est.fit(None, None, seed=0)
    cells = list(Grid(4, 2, 64).cells())
    heat = est.score(np.zeros((len(cells), 64, 64, 3), np.float32), cells)
    assert (record["alpha"], record["beta"]) == novelty_thresholds(heat.mean(axis=(1, 2)))


def test_thresholds_from_held_out_ignores_the_calibration_map(tmp_path):
    # The same world with a calibration map, but alpha and beta from the pool cells
    # the segmenter held out of training (survey cells), as evaluation.thresholds_from asks.
    config = _with_calibration_map(tmp_path)
    config["segmenter"]["params"]["val_fraction"] = 0.5
    config["missions"]["energy"] = 12
    config["evaluation"] = {"thresholds_from": "held_out"}
    result = run_pipeline(config, out=tmp_path / "run")
    record = result.records[0]
    assert record["calibration"].startswith("held-out pool cells (")
    # The random field's values at the held-out cells give the thresholds.
    held = int(record["calibration"].split("(")[1].split()[0])
    assert held >= 4
    path = json.loads((result.run_dir / "missions" / "001" / "path.json").read_text())
    est = RandomNovelty(seed=3, length_scale=0.5)
    est.prepare((4, 4))
    est.fit(None, None, seed=0)
    collected = [tuple(c) for c in path["collected"]]
    heat = est.score(np.zeros((len(collected), 64, 64, 3), np.float32), collected)
    values = set(np.round(heat.mean(axis=(1, 2)), 12))
    alpha, beta = record["alpha"], record["beta"]
    assert min(values) <= alpha <= beta <= max(values)
    config["evaluation"] = {}
    other = run_pipeline(config, out=tmp_path / "run2").records[0]
    assert other["calibration"].startswith("calibration map")
    assert (other["alpha"], other["beta"]) != (alpha, beta)
