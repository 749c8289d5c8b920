"""Assemble the tiles of "Semantic segmentation of aerial imagery" (Humans in the Loop,
imagery of the Mohammed Bin Rashid Space Centre, public domain) into one image and
one colour mask per tile, for the ``orthomosaic`` world.

Each tile of the data set is a 3 x 3 grid of parts, ``images/image_part_001.jpg`` ...
``009.jpg`` with masks ``masks/image_part_001.png`` ... in row-major order. Parts of
one row share their height and parts of one column their width only approximately,
so each row is cropped to its shortest part and the mosaic to its narrowest row
before joining (top-left anchored, which keeps image and mask aligned).

    python examples/dubai/assemble.py DATASET_DIR/Tile\\ 1 runs/dubai/tile1

writes ``image.png`` and ``mask.png`` there; ``examples/dubai/tile.yaml`` uses them.
The data set is not part of novelmap: download it from its publisher and point the
script at a tile folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

#: The colours the masks use (the data set's classes.json lists others).
CLASS_COLOURS = {
    "building": "#3C1098",
    "land": "#8429F6",
    "road": "#6EC1E4",
    "vegetation": "#FEDD3A",
    "water": "#E2A929",
}
#: Unlabelled pixels, and a few stray black ones.
IGNORE_COLOURS = ["#9B9B9B", "#000000"]
PARTS = 3


class AssemblyError(Exception):
    """A tile folder that cannot be assembled; one line saying what and where."""


def _read(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise AssemblyError(f"{path}: missing")
    array = cv2.imread(str(path), flags)
    if array is None:
        raise AssemblyError(f"{path}: not a readable image")
    return array


def join_parts(parts: list[list[np.ndarray]]) -> np.ndarray:
    """Rows cropped to their shortest part, the mosaic to its narrowest row."""
    rows = []
    for row in parts:
        height = min(p.shape[0] for p in row)
        rows.append(np.concatenate([p[:height] for p in row], axis=1))
    width = min(r.shape[1] for r in rows)
    return np.concatenate([r[:, :width] for r in rows], axis=0)


def assemble(tile: Path) -> tuple[np.ndarray, np.ndarray]:
    """The tile's image and colour mask, both RGB uint8 of the same size."""
    images, masks = [], []
    for r in range(PARTS):
        images.append([])
        masks.append([])
        for c in range(PARTS):
            name = f"image_part_{r * PARTS + c + 1:03d}"
            image = _read(tile / "images" / f"{name}.jpg", cv2.IMREAD_COLOR)
            mask = _read(tile / "masks" / f"{name}.png", cv2.IMREAD_COLOR)
            # A part's mask and image can differ by a pixel or two: crop both to the overlap.
            h, w = min(image.shape[0], mask.shape[0]), min(image.shape[1], mask.shape[1])
            images[-1].append(image[:h, :w])
            masks[-1].append(mask[:h, :w])
    image, mask = join_parts(images), join_parts(masks)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB), cv2.cvtColor(mask, cv2.COLOR_BGR2RGB)


def write(tile: Path, out: Path) -> tuple[Path, Path]:
    image, mask = assemble(tile)
    out.mkdir(parents=True, exist_ok=True)
    paths = out / "image.png", out / "mask.png"
    for path, array in zip(paths, (image, mask), strict=True):
        if not cv2.imwrite(str(path), cv2.cvtColor(array, cv2.COLOR_RGB2BGR)):
            raise AssemblyError(f"{path}: cannot be written")
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tile", type=Path, help="a tile folder holding images/ and masks/")
    parser.add_argument("out", type=Path, help="folder for image.png and mask.png")
    args = parser.parse_args(argv)
    try:
        image, mask = write(args.tile, args.out)
    except AssemblyError as exc:
        print(f"assemble: error: {exc}", file=sys.stderr)
        return 2
    h, w = cv2.imread(str(image), cv2.IMREAD_UNCHANGED).shape[:2]
    print(f"wrote {image} and {mask} ({w} x {h} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
