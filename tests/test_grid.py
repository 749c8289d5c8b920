import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from novelmap.errors import UserError
from novelmap.geo.grid import Grid, manhattan, nearest_unvisited, straight_path
from novelmap.interfaces import Cell, MapData


def _map(h, w, c=3):
    image = np.arange(h * w * c, dtype=np.float32).reshape(h, w, c)
    labels = (np.arange(h * w).reshape(h, w) % 5).astype(np.uint8)
    return MapData(image, labels)


def test_drop_leaves_out_the_partial_strip():
    grid = Grid.for_map(300, 260, cell_size=128, border="drop")
    assert grid.shape == (2, 2)


def test_pad_keeps_the_partial_strip_as_cells():
    grid = Grid.for_map(300, 260, cell_size=128, border="pad")
    assert grid.shape == (3, 3)
    data = _map(300, 260)
    img = grid.cell_image(data, (2, 2))
    lab = grid.cell_labels(data, (2, 2), ignore_index=255)
    assert img.shape == (128, 128, 3)
    # 300 - 256 = 44 real rows, 260 - 256 = 4 real columns
    assert np.array_equal(img[:44, :4], data.image[256:, 256:])
    assert (img[44:] == 0).all() and (img[:, 4:] == 0).all()
    assert (lab[44:] == 255).all() and (lab[:, 4:] == 255).all()
    assert np.array_equal(lab[:44, :4], data.labels[256:, 256:])


def test_map_smaller_than_a_cell_is_a_user_error():
    with pytest.raises(
        UserError,
        match=r"map of 300 x 100 px \(width x height\) is smaller than one cell of 128 px",
    ):
        Grid.for_map(100, 300, cell_size=128)


def test_cell_image_is_the_window():
    data = _map(256, 384)
    grid = Grid.for_map(256, 384, cell_size=128)
    assert np.array_equal(grid.cell_image(data, Cell(1, 2)), data.image[128:256, 256:384])


def test_margin_widens_the_image_but_not_the_labels():
    data = _map(384, 384)
    grid = Grid.for_map(384, 384, cell_size=128, margin=16)
    img = grid.cell_image(data, (1, 1))
    lab = grid.cell_labels(data, (1, 1), ignore_index=255)
    assert img.shape == (160, 160, 3)
    assert np.array_equal(img, data.image[112:272, 112:272])
    assert (lab[:16] == 255).all() and (lab[-16:] == 255).all()
    assert (lab[:, :16] == 255).all() and (lab[:, -16:] == 255).all()
    assert np.array_equal(lab[16:-16, 16:-16], data.labels[128:256, 128:256])
    # At the map's corner the margin reaches outside: zeros there.
    corner = grid.cell_image(data, (0, 0))
    assert (corner[:16] == 0).all() and np.array_equal(corner[16:, 16:], data.image[:144, :144])


def test_cell_outside_the_grid_raises():
    grid = Grid.for_map(256, 256, cell_size=128)
    with pytest.raises(IndexError, match=r"cell \(2, 0\) is outside the 2 x 2 grid"):
        grid.cell_image(_map(256, 256), (2, 0))


def test_neighbours_in_nesw_order_and_clipped():
    grid = Grid(3, 4)
    assert grid.neighbours((1, 1)) == [Cell(0, 1), Cell(1, 2), Cell(2, 1), Cell(1, 0)]
    assert grid.neighbours((0, 0)) == [Cell(0, 1), Cell(1, 0)]
    assert grid.neighbours((2, 3)) == [Cell(1, 3), Cell(2, 2)]


@given(
    st.tuples(st.integers(0, 20), st.integers(0, 20)),
    st.tuples(st.integers(0, 20), st.integers(0, 20)),
)
def test_straight_path_is_shortest_and_connected(a, b):
    path = straight_path(a, b)
    assert path[0] == Cell(*a) and path[-1] == Cell(*b)
    assert len(path) - 1 == manhattan(a, b)
    assert all(manhattan(p, q) == 1 for p, q in zip(path, path[1:], strict=False))


def test_nearest_unvisited_finds_the_closest_cell():
    grid = Grid(3, 3)
    visited = np.ones((3, 3), dtype=bool)
    visited[2, 2] = False
    path = nearest_unvisited(grid, (0, 0), visited)
    assert path[0] == Cell(0, 0) and path[-1] == Cell(2, 2) and len(path) == 5
    assert nearest_unvisited(grid, (0, 0), visited, max_dist=3) is None
    visited[2, 2] = True
    assert nearest_unvisited(grid, (0, 0), visited) is None
