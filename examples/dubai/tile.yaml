# A real world from the Dubai aerial imagery (see examples/dubai/assemble.py):
# tile 1 is the survey, tile 3 (the same city, another district) the calibration map.
#   python examples/dubai/assemble.py DATASET/"Tile 1" runs/dubai/tile1
#   python examples/dubai/assemble.py DATASET/"Tile 3" runs/dubai/tile3
#   novelmap run examples/dubai/tile.yaml
world:
  name: orthomosaic
  params:
    image: runs/dubai/tile1/image.png
    labels: runs/dubai/tile1/mask.png
    calibration_image: runs/dubai/tile3/image.png
    calibration_labels: runs/dubai/tile3/mask.png
    class_names: [building, land, road, vegetation, water]
    colours:
      building: "#3C1098"
      land: "#8429F6"
      road: "#6EC1E4"
      vegetation: "#FEDD3A"
      water: "#E2A929"
    ignore_colours: ["#9B9B9B", "#000000"]
    name: dubai-tile1
missions:
  count: 5
  energy: 60
output:
  dir: runs/dubai/ipp-knn
