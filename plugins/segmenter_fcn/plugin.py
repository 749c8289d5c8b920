"""Hook implementations of the built-in ``fcn`` segmenter."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_segmenter_fcn.segmenter import FCNSegmenter


@hookimpl
def novelmap_register_segmenters(register) -> None:
    register(
        "fcn",
        FCNSegmenter,
        description="FCN-8s with a VGG-16-style encoder (width-scaled), trained from scratch",
    )
