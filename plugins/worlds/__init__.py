"""novelmap built-in plugin: worlds.

``synthetic`` generates a park by a lake (``novelmap_worlds.synthetic``),
``rit18`` reads the RIT-18 orthomosaics (``novelmap_worlds.rit18``) and
``orthomosaic`` reads any image and label raster pair
(``novelmap_worlds.orthomosaic``). Hooks are in ``novelmap_worlds.plugin``.
"""
