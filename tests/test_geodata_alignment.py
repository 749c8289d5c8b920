"""Label rasters that do not lie on their image's pixel grid are refused, in one line.

A 256 x 256 GeoTIFF survey in UTM 40N (EPSG:32640), 0.5 m pixels, and label
rasters that are aligned with it, or in another CRS, shifted by 1 km, at 4x the
pixel size, a hair off (float noise), a fiftieth of a pixel off, or without any
georeferencing (PNG, plain TIFF). Everything goes through the real command line
(``novelmap.cli.main``): ``world``, ``validate`` and ``run`` exit 2 with one
``novelmap: error:`` line naming the label file and what differs, and write
nothing (a snapshot of the folder before and after); aligned pairs and
pixel-aligned rasters without georeferencing pass as before.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import support_hostile as sh
from support_worlds import class_thirds, ramp_image, write_geotiff, write_png, write_tiff

from novelmap import cli
from novelmap_worlds.raster import ALIGN_TOLERANCE_PX

CRS = "EPSG:32640"
SIZE = 256
PX = 0.5  # metres
X0, Y0 = 500_000.0, 2_700_000.0
TRANSFORM = (PX, 0.0, X0, 0.0, -PX, Y0)
NAMES = ["ground", "grass", "water"]
PREFIX = "novelmap: error: "


def shifted(dx: float = 0.0, dy: float = 0.0, px: float = PX) -> tuple[float, ...]:
    return (px, 0.0, X0 + dx, 0.0, -px, Y0 + dy)


@pytest.fixture
def site(tmp_path, monkeypatch):
    """The survey image ``image.tif`` in ``tmp_path``, the working directory."""
    monkeypatch.chdir(tmp_path)
    write_geotiff(tmp_path / "image.tif", ramp_image((SIZE, SIZE), 3), crs=CRS, transform=TRANSFORM)
    return tmp_path


def labels_tif(path: Path, *, crs: str | None = CRS, transform=TRANSFORM, size: int = SIZE) -> str:
    write_geotiff(path, class_thirds((size, size)), crs=crs, transform=transform)
    return path.name


def config(tmp_path: Path, labels: str = "labels.tif", image: str = "image.tif", **params) -> str:
    """A tiny pipeline on the orthomosaic world of ``image`` and ``labels``."""
    world = {"image": image, "labels": labels, "class_names": NAMES, **params}
    data = sh.tiny({"world": {"name": "orthomosaic", "params": world}})
    (tmp_path / "cfg.yaml").write_text(sh.dump(data))
    return "cfg.yaml"


def cli_run(capsys, *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def refused(tmp_path: Path, capsys, cfg: str = "cfg.yaml") -> list[str]:
    """``world``, ``validate`` and ``run`` of ``cfg`` each exit 2 with one error line
    and write nothing; the three lines (the same one, from the same check)."""
    lines = []
    for argv in (["world", cfg, "--png", "world.png"], ["validate", cfg], ["run", cfg, "-q"]):
        before = sh.snapshot(tmp_path)
        rc, out, err = cli_run(capsys, *argv)
        assert rc == 2, (argv, out, err)
        assert "Traceback" not in err
        assert len(err.splitlines()) == 1 and err.startswith(PREFIX), err
        assert sh.diff(before, sh.snapshot(tmp_path)) == [], argv  # nothing written
        assert not (tmp_path / "run").exists() and not (tmp_path / "world.png").exists()
        lines.append(err.strip()[len(PREFIX) :])
    assert len(set(lines)) == 1, lines
    return lines


def passes(tmp_path: Path, capsys, cfg: str = "cfg.yaml") -> str:
    """``world`` and ``validate`` exit 0; ``world``'s line."""
    rc, out, err = cli_run(capsys, "world", cfg)
    assert rc == 0, err
    assert f"survey {SIZE} x {SIZE} px" in out
    rc, out2, err = cli_run(capsys, "validate", cfg)
    assert rc == 0 and "valid (orthomosaic world" in out2, err
    return out


# -- aligned: as before ---------------------------------------------------------------


def test_an_aligned_pair_passes(site, capsys):
    labels_tif(site / "labels.tif")
    passes(site, capsys, config(site))


def test_the_same_crs_written_as_wkt_is_the_same_crs(site, capsys):
    from rasterio.crs import CRS as RioCRS

    labels_tif(site / "labels.tif", crs=RioCRS.from_string(CRS).to_wkt())
    passes(site, capsys, config(site))


def test_float_noise_below_the_tolerance_passes(site, capsys):
    # 1e-12 relative on the pixel size, a thousandth of a pixel on the origin
    noisy = (PX * (1 + 1e-12), 1e-15, X0 + PX / 1000, -1e-15, -PX * (1 - 1e-12), Y0 - PX / 1000)
    labels_tif(site / "labels.tif", transform=noisy)
    passes(site, capsys, config(site))


def test_the_tolerance_is_a_hundredth_of_a_pixel(site, capsys):
    assert ALIGN_TOLERANCE_PX == 0.01
    labels_tif(site / "labels.tif", transform=shifted(dx=PX * 0.005))  # half the tolerance
    passes(site, capsys, config(site))
    labels_tif(site / "off.tif", transform=shifted(dx=PX * 0.02))  # twice the tolerance
    (line,) = set(refused(site, capsys, config(site, labels="off.tif")))
    assert line.startswith("orthomosaic: off.tif: origin 0.01 m (0.02 px) east of image.tif's;")


# -- refused: another CRS, origin, pixel size ------------------------------------------


@pytest.mark.parametrize(
    "crs, transform",
    [
        ("EPSG:32639", TRANSFORM),  # the next UTM zone, same numbers
        ("EPSG:4326", (4.5e-6, 0.0, 55.0, 0.0, -4.5e-6, 24.4)),  # lon / lat degrees
    ],
    ids=["utm39", "wgs84"],
)
def test_labels_in_another_crs_are_refused(site, capsys, crs, transform):
    labels_tif(site / "labels.tif", crs=crs, transform=transform)
    (line,) = set(refused(site, capsys, config(site)))
    assert line.startswith(f"orthomosaic: labels.tif: CRS {crs}, not image.tif's {CRS}; "), line
    assert "labels must cover the same pixels as their image" in line
    assert f"gdalwarp -t_srs {CRS} -te 500000 2699872 500128 2700000 -ts 256 256 -r near" in line


def test_labels_shifted_by_a_kilometre_are_refused(site, capsys):
    labels_tif(site / "labels.tif", transform=shifted(dx=1000.0))
    (line,) = set(refused(site, capsys, config(site)))
    assert line.startswith("orthomosaic: labels.tif: origin 1000 m (2000 px) east of image.tif's; ")
    assert "rio warp labels.tif labels_aligned.tif --like image.tif --resampling nearest" in line


def test_a_survey_read_window_by_window_is_checked_alike(site, capsys, monkeypatch):
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", "0")  # every GDAL raster is windowed
    labels_tif(site / "labels.tif")
    passes(site, capsys, config(site))
    labels_tif(site / "shifted.tif", transform=shifted(dx=1000.0))
    (line,) = set(refused(site, capsys, config(site, labels="shifted.tif")))
    assert line.startswith("orthomosaic: shifted.tif: origin 1000 m (2000 px) east of image.tif's;")


def test_a_shift_in_both_directions_names_both(site, capsys):
    labels_tif(site / "labels.tif", transform=shifted(dx=-250.25, dy=-1000.0))
    (line,) = set(refused(site, capsys, config(site)))
    assert "origin 250.25 m (500.5 px) west and 1000 m (2000 px) south of image.tif's" in line


@pytest.mark.parametrize("size", [SIZE // 4, SIZE], ids=["same-extent", "same-size"])
def test_labels_at_four_times_the_pixel_size_are_refused(site, capsys, size):
    # same extent: 64 x 64 px of 2 m (the size check alone would not say why);
    # same size: 256 x 256 px of 2 m, four times the area
    labels_tif(site / "labels.tif", transform=shifted(px=4 * PX), size=size)
    (line,) = set(refused(site, capsys, config(site)))
    assert line.startswith(
        "orthomosaic: labels.tif: pixel size 2 x 2 m, 4 times image.tif's 0.5 x 0.5 m; "
    ), line


def test_flipped_labels_are_refused(site, capsys):
    # the same ground, stored south-up: by position, every row would be mirrored
    labels_tif(site / "labels.tif", transform=(PX, 0.0, X0, 0.0, PX, Y0 - SIZE * PX))
    (line,) = set(refused(site, capsys, config(site)))
    assert "pixel axes (a, b, d, e) (0.5, 0, 0, 0.5), not image.tif's (0.5, 0, 0, -0.5)" in line


def test_an_aligned_grid_of_another_size_gets_the_size_message(site, capsys):
    labels_tif(site / "labels.tif", size=128)  # same origin and pixels, a quarter of the map
    (line,) = set(refused(site, capsys, config(site)))
    assert "but labels labels.tif are 128 x 128 px" in line and "expected the same size" in line


def test_the_suggested_rio_warp_fixes_the_labels(site, capsys):
    labels_tif(site / "labels.tif", transform=shifted(dx=3 * PX, dy=-2 * PX))
    (line,) = set(refused(site, capsys, config(site)))
    command = re.search(r"\(or (rio warp .*)\)$", line).group(1)
    rio = Path(sys.executable).with_name("rio")
    subprocess.run([str(rio), *shlex.split(command)[1:]], check=True, capture_output=True)
    passes(site, capsys, config(site, labels="labels_aligned.tif"))


# -- calibration and test pairs ------------------------------------------------------------


def test_calibration_and_test_labels_are_checked_against_their_own_image(site, capsys):
    labels_tif(site / "labels.tif")
    other = (0.25, 0.0, 400_000.0, 0.0, -0.25, 2_600_000.0)  # another flight, zone 39
    write_geotiff(site / "cal.tif", ramp_image((SIZE, SIZE), 3), crs="EPSG:32639", transform=other)
    labels_tif(site / "cal_labels.tif", crs="EPSG:32639", transform=other)
    # another CRS, extent and resolution than the survey: fine, it is another map
    passes(site, capsys, config(site, calibration_image="cal.tif", calibration_labels="cal_labels.tif"))  # fmt: skip
    # labels in the survey's georeferencing, as a calibration or a test map: refused
    labels_tif(site / "cal_bad.tif")
    for kind in ("calibration", "test"):
        cfg = config(site, **{f"{kind}_image": "cal.tif", f"{kind}_labels": "cal_bad.tif"})
        (line,) = set(refused(site, capsys, cfg))
        assert line.startswith(
            "orthomosaic: cal_bad.tif: CRS EPSG:32640, not cal.tif's EPSG:32639; "
        )


# -- without georeferencing: by position, as before ----------------------------------------


def test_png_worlds_are_unaffected(site, capsys):
    write_png(site / "image.png", ramp_image((SIZE, SIZE), 3))
    write_png(site / "labels.png", class_thirds((SIZE, SIZE)))
    passes(site, capsys, config(site, image="image.png", labels="labels.png"))


def test_a_geotiff_image_with_png_labels_is_paired_by_position(site, capsys):
    write_png(site / "labels.png", class_thirds((SIZE, SIZE)))
    passes(site, capsys, config(site, labels="labels.png"))
    # a plain TIFF (no GeoTIFF tags) likewise; and a GeoTIFF with plain image
    write_tiff(site / "plain.tif", class_thirds((SIZE, SIZE)))
    passes(site, capsys, config(site, labels="plain.tif"))
    write_tiff(site / "plain_image.tif", ramp_image((SIZE, SIZE), 3))
    labels_tif(site / "labels.tif", transform=shifted(dx=1000.0))  # nothing to compare with
    passes(site, capsys, config(site, image="plain_image.tif"))


def test_png_labels_with_a_world_file_are_georeferenced(site, capsys):
    write_png(site / "labels.png", class_thirds((SIZE, SIZE)))
    # a world file gives the centre of the top-left pixel: here 1 km east of the image's
    (site / "labels.pgw").write_text(f"{PX}\n0\n0\n{-PX}\n{X0 + 1000 + PX / 2}\n{Y0 - PX / 2}\n")
    (line,) = set(refused(site, capsys, config(site, labels="labels.png")))
    assert line.startswith("orthomosaic: labels.png: origin 1000 m (2000 px) east of image.tif's;")
    (site / "labels.pgw").write_text(f"{PX}\n0\n0\n{-PX}\n{X0 + PX / 2}\n{Y0 - PX / 2}\n")
    passes(site, capsys, config(site, labels="labels.png"))


def test_labels_with_a_transform_but_no_crs_are_compared_by_transform(site, capsys):
    labels_tif(site / "labels.tif", crs=None)
    passes(site, capsys, config(site))
    labels_tif(site / "shifted.tif", crs=None, transform=shifted(dy=1000.0))
    (line,) = set(refused(site, capsys, config(site, labels="shifted.tif")))
    assert "origin 1000 m (2000 px) north of image.tif's" in line


def test_the_world_keeps_the_image_georeferencing(site):
    from support_worlds import ortho_world

    labels_tif(site / "labels.tif")
    world = ortho_world(image="image.tif", labels="labels.tif", class_names=NAMES).load()
    assert world.crs == CRS and world.transform == pytest.approx(TRANSFORM)
    assert np.array_equal(world.survey.labels, class_thirds((SIZE, SIZE)))
