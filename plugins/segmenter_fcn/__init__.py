"""novelmap built-in plugin ``fcn``: an FCN-8s segmenter with a VGG-16-style encoder.

``FCNSegmenter`` implements ``novelmap.api.Segmenter``; ``FCN8s`` is the
plain torch network; ``FCNParams`` the plugin's parameters.
"""

from novelmap_segmenter_fcn.network import FCN8s
from novelmap_segmenter_fcn.params import FCNParams
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

__all__ = ["FCN8s", "FCNParams", "FCNSegmenter"]
