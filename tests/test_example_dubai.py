"""examples/dubai/assemble.py: parts of slightly different sizes join into one aligned mosaic."""

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from novelmap.config import load_config

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("assemble", ROOT / "examples/dubai/assemble.py")
assemble = importlib.util.module_from_spec(spec)
spec.loader.exec_module(assemble)

# Heights per part row and widths per part column, each part off by a pixel or so.
HEIGHTS = [[30, 31, 30], [20, 20, 21], [25, 26, 25]]
WIDTHS = [[40, 35, 30], [41, 35, 30], [40, 36, 29]]


def _write_tile(root: Path) -> np.ndarray:
    """Parts cut from one known RGB field; returns the field."""
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    field = np.random.default_rng(0).integers(0, 256, (100, 120, 3), dtype=np.uint8)
    y = 0
    for r in range(3):
        x = 0
        for c in range(3):
            h, w = HEIGHTS[r][c], WIDTHS[r][c]
            part = field[y : y + h, x : x + w]
            name = f"image_part_{r * 3 + c + 1:03d}"
            # Lossless bytes under the .jpg name (OpenCV reads by content), so the
            # test can compare pixels exactly.
            ok, buf = cv2.imencode(".png", cv2.cvtColor(part, cv2.COLOR_RGB2BGR))
            (root / "images" / f"{name}.jpg").write_bytes(buf.tobytes())
            cv2.imwrite(str(root / "masks" / f"{name}.png"), cv2.cvtColor(part, cv2.COLOR_RGB2BGR))
            x += w
        y += min(HEIGHTS[r])
    return field


def test_parts_join_cropped_to_the_shortest_part_and_narrowest_row(tmp_path):
    field = _write_tile(tmp_path / "tile")
    image, mask = assemble.assemble(tmp_path / "tile")
    # Rows are cut to 30, 20 and 25 px; rows are 105, 106 and 105 px wide: 105 is kept.
    assert image.shape == (30 + 20 + 25, 105, 3)
    np.testing.assert_array_equal(image, mask)
    # Each part row starts where the previous row's shortest part ended, left-aligned.
    y = 0
    for r in range(3):
        x = 0
        for c in range(3):
            h = min(HEIGHTS[r])
            w = min(WIDTHS[r][c], 105 - x)
            np.testing.assert_array_equal(image[y : y + h, x : x + w], field[y : y + h, x : x + w])
            x += WIDTHS[r][c]
        y += min(HEIGHTS[r])


def test_a_missing_part_is_one_line(tmp_path, capsys):
    _write_tile(tmp_path / "tile")
    (tmp_path / "tile" / "masks" / "image_part_005.png").unlink()
    assert assemble.main([str(tmp_path / "tile"), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"assemble: error: {tmp_path / 'tile' / 'masks' / 'image_part_005.png'}: missing"
    ]
    assert not (tmp_path / "out").exists()


def test_the_example_pipeline_reads_the_assembled_tiles(tmp_path, monkeypatch):
    for tile in ("tile1", "tile3"):
        _write_tile(tmp_path / "src" / tile)
        assemble.write(tmp_path / "src" / tile, tmp_path / "runs" / "dubai" / tile)
    monkeypatch.chdir(tmp_path)
    cfg = load_config(ROOT / "examples/dubai/tile.yaml")
    assert cfg.world.params["colours"] == assemble.CLASS_COLOURS
    assert cfg.world.params["ignore_colours"] == assemble.IGNORE_COLOURS


@pytest.mark.skipif(
    not (ROOT.parent / "shared/data/dubai-dev/tile1").is_dir(), reason="development tiles absent"
)
def test_the_development_tiles_assemble_to_their_documented_sizes():
    image, mask = assemble.assemble(ROOT.parent / "shared/data/dubai-dev/tile2")
    assert image.shape[:2] == mask.shape[:2] == (1632, 1528)
