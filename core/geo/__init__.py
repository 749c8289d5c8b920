"""The site's geometry and geodata: the grid of cells, maps read by window,
the georeferenced outputs (GeoTIFF, GeoJSON, QGroundControl plans), class
colours and the world's picture."""
