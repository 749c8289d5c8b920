"""``ipp``: the potential-field informative path planner (Algorithm 1 of the paper).

Convention. Novelty ``D`` is "higher = more novel" in novelmap, while the
paper's drone descends a potential. So the potential here is

    phi(p) = -D(p) + border(p) + visited(p)

and the drone moves to the neighbour with the **lowest** temporary potential
``phi_hat``: novel cells are low, hence attractive; penalties raise a cell.

Units. Estimators score on very different scales (a kNN distance, a flow's
negative log-likelihood), so every novelty is measured in *threshold units*:
``z = (D - alpha) / (beta - alpha)``, which puts alpha at 0 and beta at 1.
Every constant below (initial novelty, penalties, gradient gain) is in these
units, so one set of defaults works for every estimator. (With
``alpha == beta`` the scale is taken as 1.)

One step at cell ``x_t`` with mean novelty ``D_t`` and heatmap gradient ``g``:

1. ``D(x_t) <- D_t``; cells not yet seen keep ``initial_novelty`` (default
   0.5, halfway between alpha and beta: an unknown cell is more promising than
   a familiar one, less than a confirmed novel one). ``phi`` is rebuilt.
2. ``phi_hat <- phi``, then by regime:

   * low (``D_t <= alpha``): unchanged;
   * medium (``alpha < D_t <= beta``): the neighbour in direction ``u`` gets
     ``gradient_gain * max(0, <g/|g|, u>)`` subtracted, so the neighbour the
     gradient points at (towards rising novelty) is pulled hardest;
   * high (``D_t > beta``): ``phi_hat`` is smoothed by the 3 x 3 box filter, so
     each cell is judged by its surroundings and the drone keeps to the
     informative region. At the grid's edges the filter averages only the
     cells inside the grid (no padding values leak in).

3. Edge of an informative region (``D_{t-1} > beta >= D_t``): the cell straight
   ahead, in the direction of the last move, gets ``forward_penalty`` added,
   so the drone turns back towards the region instead of leaving it.
4. The drone moves to the affordable, unvisited neighbour of lowest
   ``phi_hat`` (ties broken with ``spec.rng``). If none is unvisited, it flies
   the shortest route to the nearest unvisited cell it can reach and come back
   from; if there is none, it flies home. With no slack left for a detour
   only homeward neighbours are affordable, so the field still picks among
   the shortest paths home.

What persists: nothing across missions. The visited penalty and the observed
novelties are per mission, as in the paper: after a mission the segmenter is
retrained on what was collected, so the next model already finds those cells
familiar, and novelty measured under the old model is stale. Within a mission
the visited penalty still matters: it raises visited cells in the smoothed
field and on the way home.

The border penalty is a simulation aid (as in the paper): it ramps linearly
from ``border_penalty`` on the outermost ring of cells to 0 at
``border_width`` cells in, keeping the drone off the edges of the site.

Cost per step. The choice reads ``phi_hat`` at the 4 neighbours only, and
``phi_hat`` there depends on ``phi`` within 2 cells of the drone at most (the
3 x 3 smoothing of a neighbour reaches one cell further). So each step builds
``phi`` and ``phi_hat`` on the 5 x 5 window around the drone (cut at the
grid's edges, which is exactly where the whole-grid filter stops too), not on
the whole grid: a step costs the same on a 10 x 10 and a 1000 x 1000 grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.errors import UserError
from novelmap.interfaces import DIRECTIONS, Cell, MissionSpec, Observation
from novelmap_planners.base import GridPlanner
from novelmap_planners.energy import affordable_neighbours, route_to_nearest_unvisited

Regime = Literal["low", "medium", "high"]
_TIE = 1e-9  # potentials are O(1) in threshold units; closer than this is a tie
#: Cells around the drone that ``phi_hat`` at its neighbours can depend on.
_REACH = 2


# -- the pieces of Algorithm 1, each a pure function on arrays -----------------


def regime(novelty: float, alpha: float, beta: float) -> Regime:
    """Which branch of the algorithm a cell's mean novelty falls in."""
    if novelty <= alpha:
        return "low"
    return "medium" if novelty <= beta else "high"


def border_penalty_map(shape: tuple[int, int], penalty: float, width: int) -> np.ndarray:
    """``penalty * (width - k) / width`` on cells ``k < width`` cells from the edge, else 0."""
    if width == 0 or penalty == 0:
        return np.zeros(shape)
    rows, cols = np.indices(shape)
    to_edge = np.minimum.reduce([rows, cols, shape[0] - 1 - rows, shape[1] - 1 - cols])
    return penalty * np.clip((width - to_edge) / width, 0.0, None)


def potential(
    novelty: np.ndarray, visited: np.ndarray, border: np.ndarray, visited_penalty: float
) -> np.ndarray:
    """``phi = -D + border + visited_penalty * visited``; low is attractive."""
    return -np.asarray(novelty, dtype=np.float64) + border + visited_penalty * visited


def push_gradient(
    phi_hat: np.ndarray, cell: tuple[int, int], gradient: tuple[float, float], gain: float
) -> np.ndarray:
    """Make the neighbours the gradient points at more attractive (medium regime).

    Neighbour in direction ``u`` gets ``gain * max(0, <g/|g|, u>)`` subtracted;
    a zero or non-finite gradient changes nothing.
    """
    out = np.array(phi_hat, dtype=np.float64)
    g = np.asarray(gradient, dtype=np.float64)
    norm = float(np.hypot(*g))
    if not np.isfinite(norm) or norm == 0.0:
        return out
    for d in DIRECTIONS:
        n = (cell[0] + d.row, cell[1] + d.col)
        if 0 <= n[0] < out.shape[0] and 0 <= n[1] < out.shape[1]:
            out[n] -= gain * max(0.0, (g[0] * d.row + g[1] * d.col) / norm)
    return out


def box_smooth(phi: np.ndarray) -> np.ndarray:
    """3 x 3 box filter; at the edges the mean is over the cells inside the grid."""
    phi = np.asarray(phi, dtype=np.float64)
    rows, cols = phi.shape
    padded = np.pad(phi, 1)
    inside = np.pad(np.ones_like(phi), 1)
    total = np.zeros_like(phi)
    count = np.zeros_like(phi)
    for dr in range(3):
        for dc in range(3):
            total += padded[dr : dr + rows, dc : dc + cols]
            count += inside[dr : dr + rows, dc : dc + cols]
    return total / count


def add_forward_penalty(
    phi_hat: np.ndarray, cell: tuple[int, int], heading: tuple[int, int], penalty: float
) -> np.ndarray:
    """Raise the cell straight ahead of ``cell`` in direction ``heading`` (if on the grid)."""
    out = np.array(phi_hat, dtype=np.float64)
    ahead = (cell[0] + heading[0], cell[1] + heading[1])
    if 0 <= ahead[0] < out.shape[0] and 0 <= ahead[1] < out.shape[1]:
        out[ahead] += penalty
    return out


def temporary_potential(
    phi: np.ndarray,
    cell: tuple[int, int],
    novelty: float,
    gradient: tuple[float, float],
    *,
    alpha: float,
    beta: float,
    prev_novelty: float | None,
    heading: tuple[int, int] | None,
    gradient_gain: float,
    forward_penalty: float,
) -> np.ndarray:
    """``phi_hat`` of one step: the regime's change to ``phi``, then the edge penalty."""
    branch = regime(novelty, alpha, beta)
    if branch == "medium":
        phi_hat = push_gradient(phi, cell, gradient, gradient_gain)
    elif branch == "high":
        phi_hat = box_smooth(phi)
    else:
        phi_hat = np.array(phi, dtype=np.float64)
    leaving = prev_novelty is not None and prev_novelty > beta >= novelty
    if leaving and heading is not None:
        phi_hat = add_forward_penalty(phi_hat, cell, heading, forward_penalty)
    return phi_hat


def lowest(phi_hat: np.ndarray, candidates: Sequence[Cell], rng: np.random.Generator) -> Cell:
    """The candidate of lowest ``phi_hat``; exact-ish ties are broken by ``rng``."""
    values = np.array([phi_hat[c] for c in candidates])
    tied = np.flatnonzero(values <= values.min() + _TIE)
    if len(tied) == 1:
        return candidates[int(tied[0])]
    return candidates[int(tied[int(rng.integers(len(tied)))])]


# -- the planner ---------------------------------------------------------------


class IPPParams(BaseModel):
    """Parameters of ``ipp``; novelties and penalties are in threshold units (alpha = 0, beta = 1)."""

    model_config = ConfigDict(extra="forbid")

    initial_novelty: float = Field(
        0.5, description="novelty assumed for cells not yet seen, in threshold units"
    )
    visited_penalty: float = Field(
        1.0, ge=0.0, description="potential added to cells already visited in this mission"
    )
    border_penalty: float = Field(
        0.5, ge=0.0, description="potential added to the outermost ring of cells"
    )
    border_width: int = Field(
        2, ge=0, description="cells over which the border penalty ramps down to 0"
    )
    gradient_gain: float = Field(
        1.0, ge=0.0, description="pull towards rising novelty in the medium regime"
    )
    forward_penalty: float = Field(
        1.0, ge=0.0, description="potential added straight ahead when leaving a novel region"
    )


class IPPPlanner(GridPlanner):
    """Potential-field planner drawn towards novel cells; see the module docstring.

    Fitted per mission: ``novelty_`` (every cell's D in threshold units),
    ``border_``, ``previous_`` (the last cell and its novelty), and of the
    last step ``window_`` (its ``(row0, col0)`` corner on the grid) with
    ``phi_`` and ``phi_hat_`` on that window (the 5 x 5 cells around the
    drone, cut at the grid's edges; see "Cost per step").
    """

    name = "ipp"
    requires_novelty = True

    def __init__(
        self,
        *,
        initial_novelty: float = 0.5,
        visited_penalty: float = 1.0,
        border_penalty: float = 0.5,
        border_width: int = 2,
        gradient_gain: float = 1.0,
        forward_penalty: float = 1.0,
    ) -> None:
        self.initial_novelty = initial_novelty
        self.visited_penalty = visited_penalty
        self.border_penalty = border_penalty
        self.border_width = border_width
        self.gradient_gain = gradient_gain
        self.forward_penalty = forward_penalty

    def _begin(self, spec: MissionSpec) -> None:
        if spec.thresholds is None:
            raise UserError(
                "ipp planner: the mission spec has no novelty thresholds (alpha, beta); "
                "ipp needs a novelty model (the pipeline flies the bootstrap planner first)"
            )
        alpha, beta = (float(t) for t in spec.thresholds)
        if not (np.isfinite(alpha) and np.isfinite(beta) and alpha <= beta):
            raise UserError(
                f"ipp planner: thresholds must be finite with alpha <= beta, got {(alpha, beta)}"
            )
        self.alpha_ = alpha
        self.scale_ = beta - alpha if beta > alpha else 1.0
        self.beta_units_ = (beta - alpha) / self.scale_  # 1, or 0 when alpha == beta
        self.novelty_ = np.full(self.grid_.shape, float(self.initial_novelty))
        self.border_ = border_penalty_map(self.grid_.shape, self.border_penalty, self.border_width)
        self.rng_ = spec.rng
        self.previous_: tuple[Cell, float] | None = None
        self.phi_ = self.phi_hat_ = None

    def _units(self, novelty: float) -> float:
        """Novelty in threshold units; a NaN reading counts as an unseen cell."""
        if not np.isfinite(novelty):
            return float(self.initial_novelty)
        return (float(novelty) - self.alpha_) / self.scale_

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        if observation.novelty is None:
            raise UserError(
                f"ipp planner: the observation at {tuple(here)} has no novelty; "
                "ipp needs a novelty model (the pipeline flies the bootstrap planner first)"
            )
        z = self._units(observation.novelty)
        self.novelty_[here] = z
        prev_novelty, heading = None, None
        if self.previous_ is not None:
            prev_cell, prev_novelty = self.previous_
            heading = (here.row - prev_cell.row, here.col - prev_cell.col)
        # Only the window around the drone matters (module docstring, "Cost per step").
        r0, c0 = max(here.row - _REACH, 0), max(here.col - _REACH, 0)
        window = np.s_[r0 : here.row + _REACH + 1, c0 : here.col + _REACH + 1]
        local = Cell(here.row - r0, here.col - c0)
        self.window_ = (r0, c0)
        self.phi_ = potential(
            self.novelty_[window], self.visited_[window], self.border_[window], self.visited_penalty
        )
        self.phi_hat_ = temporary_potential(
            self.phi_,
            local,
            z,
            observation.gradient or (0.0, 0.0),
            alpha=0.0,
            beta=self.beta_units_,
            prev_novelty=prev_novelty,
            heading=heading,
            gradient_gain=self.gradient_gain,
            forward_penalty=self.forward_penalty,
        )
        self.previous_ = (here, z)

        energy = observation.energy_left
        moves = affordable_neighbours(self.grid_, here, self.home_, energy)
        fresh = [n for n in moves if not self.visited_[n]]
        if fresh:
            choice = lowest(self.phi_hat_, [Cell(n.row - r0, n.col - c0) for n in fresh], self.rng_)
            return Cell(choice.row + r0, choice.col + c0)
        route = route_to_nearest_unvisited(self.grid_, here, self.home_, energy, self.visited_)
        return route[1] if route else None
