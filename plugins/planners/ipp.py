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
``alpha == beta`` the scale is taken as 1.) The conversion is the kernel's,
``MissionMemory.threshold_units``, the one the mission memory and the
acquisition candidates are measured with.

One step at cell ``x_t`` with mean novelty ``D_t`` and heatmap gradient ``g``:

1. ``D(x_t) <- D_t``; cells not yet seen keep their prior: ``initial_novelty``
   (default 0.5, halfway between alpha and beta: an unknown cell is more
   promising than a familiar one, less than a confirmed novel one), raised
   by the mission memory where ``memory_prior`` is on (the default; below).
   A reading that is not finite (NaN, +inf or -inf) counts as no reading:
   the cell keeps its prior (``initial_novelty``, or with the memory the
   prior built from earlier missions). ``phi`` is rebuilt.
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

What persists: the planner itself keeps nothing across missions (its
``state_dict`` is empty); what earlier missions left is handed in by the
pipeline as ``spec.memory`` (``MissionMemory``), and ipp uses it in two ways,
each a parameter (both on by default; with both off, or without a memory,
ipp flies bit for bit as memory-less ipp did, which is the paper's algorithm
with the deviations documented here: threshold units, the border penalty,
the forward penalty's trigger, the routes of step 4):

* ``memory_annotated``: the cells already annotated (in the labelled pool)
  count as visited from the mission's first step: they carry the visited
  penalty and are no "fresh" neighbours, so a drone whose home lies in
  ground collected before leaves it at once (step 4: boxed in, it routes out).
  Their images are in the pool; flying them again collects nothing new.
* ``memory_prior``: cells not yet seen in this mission start from a prior
  built from earlier observations, instead of ``initial_novelty`` (``c``)
  everywhere. With ``z`` a remembered novelty (threshold units of the mission
  that observed it), ``k`` the missions since that observation (1 for the
  previous mission) and ``w = memory_decay ** k``:

  - a cell observed as novel (``z > 1``, above beta) that is not annotated
    (flown, but left out of the pool by ``missions.annotation_budget`` or an
    unannotated return leg) starts at ``c + w * (z - c)``;
  - a never-observed, unannotated 4-neighbour ``n`` of a cell observed as
    novel (annotated or not), in direction ``u`` from it, starts at
    ``c + w * max(0, <g/|g|, u>) * (z - c)``, ``g`` the gradient observed
    there: the novel region probably goes on where its gradient pointed;
  - the prior is the largest of these and ``c`` (it only ever raises a cell
    above ``c``); annotated cells get none (the model trained on them),
    and cells observed as not novel keep ``c``.

  The prior sets ``D`` of those cells in ``phi`` (step 1), so a remembered
  frontier within reach of the field pulls the drone like a novel cell. And
  when boxed in (step 4), instead of the nearest unvisited cell the drone
  heads for the reachable unvisited cell ``t`` of largest
  ``D(t) - memory_travel_cost * d(x_t, t)`` (``d`` in moves) if that beats
  the nearest one, one shortest-path step at a time (rows first): a frontier
  a mission left behind beyond ground already collected is worth
  ``(D(t) - c) / memory_travel_cost`` extra moves of approach.

* ``memory_overview``: with a pass at altitude (``missions.overview``) the
  memory carries each cell's coarse value (``MissionMemory.overview``, threshold
  units of the overview's own quantiles); a cell the pass saw starts from it
  instead of ``c``, unless the memory's prior raised the cell (a
  full-resolution reading outweighs a blurred one) or the cell is annotated.
  Without an overview nothing changes.

The prior shapes preferences only: every move is still an affordable
neighbour (the route is to a reachable cell, so every step of it is
affordable), and the way home is unchanged. The visited penalty raises
visited cells (this mission's, and with ``memory_annotated`` the pool's) in
the field and, in the high regime, in the smoothed field around them; step 4
already excludes visited neighbours, so the penalty changes a choice only
through the smoothing. (In 150 missions without a reading above beta it
never changed a path.)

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

from novelmap.api import (
    DIRECTIONS,
    Cell,
    Configurable,
    MissionMemory,
    MissionSpec,
    Observation,
    PlannerTags,
    UserError,
    manhattan,
)
from novelmap_planners.base import GridPlanner
from novelmap_planners.energy import (
    affordable_neighbours,
    route_to_nearest_unvisited,
    step_towards,
)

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


def _shifted(values: np.ndarray, d: Cell, fill: float) -> np.ndarray:
    """``out[r + d.row, c + d.col] = values[r, c]`` (what lands off the grid is dropped)."""
    rows, cols = values.shape
    out = np.full(values.shape, fill, dtype=np.float64)
    dst_r = slice(max(d.row, 0), rows + min(d.row, 0))
    dst_c = slice(max(d.col, 0), cols + min(d.col, 0))
    src_r = slice(max(-d.row, 0), rows + min(-d.row, 0))
    src_c = slice(max(-d.col, 0), cols + min(-d.col, 0))
    out[dst_r, dst_c] = values[src_r, src_c]
    return out


def memory_prior(memory: MissionMemory, mission: int, initial: float, decay: float) -> np.ndarray:
    """Every cell's novelty (threshold units) before mission ``mission`` sees it.

    ``initial`` everywhere, raised by earlier observations (module docstring,
    ``memory_prior``): a cell observed as novel and not annotated to
    ``c + w (z - c)``; a never-observed, unannotated neighbour of a novel cell
    to ``c + w max(0, cos) (z - c)``, ``cos`` between the gradient observed at
    the novel cell and the direction to the neighbour; the largest wins, never
    below ``c``. ``w = decay ** (mission - observed mission)``. Observations
    of mission ``mission`` or later are ignored.
    """
    c = float(initial)
    z = np.asarray(memory.novelty, dtype=np.float64)
    seen_in = np.asarray(memory.mission)
    annotated = np.asarray(memory.annotated, dtype=bool)
    observed = (seen_in > 0) & (seen_in < mission) & np.isfinite(z)
    prior = np.full(z.shape, c)
    novel = observed & (z > 1.0)
    if not novel.any():
        return prior
    since = np.where(novel, mission - seen_in, 1)
    w = np.where(novel, float(decay) ** since.astype(np.float64), 0.0)
    excess = np.where(novel, w * (z - c), 0.0)
    own = novel & ~annotated
    prior[own] = np.maximum(prior[own], c + excess[own])
    g = np.asarray(memory.gradient, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        norm = np.hypot(g[..., 0], g[..., 1])
    pointing = novel & np.isfinite(norm) & (norm > 0)
    if not pointing.any():
        return prior
    open_ = ~observed & ~annotated
    safe = np.where(pointing, norm, 1.0)
    for d in DIRECTIONS:
        cos = np.where(pointing, (g[..., 0] * d.row + g[..., 1] * d.col) / safe, 0.0)
        pull = np.where(cos > 0, c + np.maximum(cos, 0.0) * excess, -np.inf)
        landed = _shifted(pull, d, -np.inf)
        prior = np.where(open_, np.maximum(prior, landed), prior)
    return prior


def overview_prior(prior: np.ndarray, memory: MissionMemory, initial: float) -> np.ndarray:
    """``prior`` with the overview's coarse value (``memory.overview``, threshold units)
    on the cells the pass saw, where the memory did not raise the cell above ``initial``
    (a full-resolution reading of a novel cell outweighs a blurred one); annotated
    cells keep theirs (the model trained on them)."""
    overview = np.asarray(memory.overview, dtype=np.float64)
    use = np.isfinite(overview) & ~(prior > initial) & ~np.asarray(memory.annotated, dtype=bool)
    return np.where(use, overview, prior)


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
        1.0,
        ge=0.0,
        description="potential added to visited cells: this mission's, and with "
        "memory_annotated the cells annotated in earlier missions",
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
    memory_annotated: bool = Field(
        True,
        description="cells annotated in earlier missions (in the labelled pool) count as "
        "visited from the mission's start",
    )
    memory_prior: bool = Field(
        True,
        description="unseen cells start above initial_novelty where earlier missions saw them "
        "novel (not annotated) or a novel cell's gradient pointed at them",
    )
    memory_overview: bool = Field(
        True,
        description="unseen cells start from the overview's coarse value where the pass at "
        "altitude saw them (missions.overview), unless the memory raised them",
    )
    memory_decay: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="weight of an earlier observation in the prior, per mission since it, 0 to 1",
    )
    memory_travel_cost: float = Field(
        0.1,
        ge=0.0,
        description="when boxed in: prior novelty (threshold units) each extra move towards a "
        "remembered cell must be worth, against the nearest unvisited cell",
    )


class IPPPlanner(Configurable, GridPlanner):
    """Potential-field planner drawn towards novel cells; see the module docstring.

    Fitted per mission: ``thresholds_`` (the mission's ``(alpha, beta)``),
    ``novelty_`` (every cell's D in threshold units),
    ``prior_`` (what ``novelty_`` started from: ``initial_novelty`` or the
    memory's prior), ``annotated_`` (the memory's annotated cells, all False
    without memory or with ``memory_annotated`` off), ``border_``,
    ``previous_`` (the last cell and its novelty), and of the
    last step ``window_`` (its ``(row0, col0)`` corner on the grid) with
    ``phi_`` and ``phi_hat_`` on that window (the 5 x 5 cells around the
    drone, cut at the grid's edges; see "Cost per step").
    """

    name = "ipp"
    tags = PlannerTags(requires_novelty=True)

    Params = IPPParams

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
        self.thresholds_ = (alpha, beta)
        # 1, or 0 when alpha == beta.
        self.beta_units_ = MissionMemory.threshold_units(beta, self.thresholds_)
        shape, memory = self.grid_.shape, spec.memory
        if memory is not None:
            problem = memory.problem(shape)
            if problem is not None:
                raise UserError(f"ipp planner: the mission memory does not fit the grid: {problem}")
        self.annotated_ = np.zeros(shape, dtype=bool)
        if self.memory_annotated and memory is not None:
            self.annotated_ = np.array(memory.annotated, dtype=bool)
            self.visited_ |= self.annotated_
        if self.memory_prior and memory is not None:
            self.prior_ = memory_prior(
                memory, int(spec.mission), float(self.initial_novelty), float(self.memory_decay)
            )
        else:
            self.prior_ = np.full(shape, float(self.initial_novelty))
        if self.memory_overview and memory is not None and memory.overview is not None:
            self.prior_ = overview_prior(self.prior_, memory, float(self.initial_novelty))
        self.novelty_ = self.prior_.copy()
        # The cells the prior raised, for the boxed-in choice (module docstring).
        rows, cols = np.nonzero(self.prior_ > float(self.initial_novelty))
        self.remembered_ = (rows, cols, self.prior_[rows, cols])
        self.border_ = border_penalty_map(self.grid_.shape, self.border_penalty, self.border_width)
        self.rng_ = spec.rng
        self.previous_: tuple[Cell, float] | None = None
        self.phi_ = self.phi_hat_ = None

    def _units(self, novelty: float, cell: Cell) -> float:
        """Novelty in threshold units; a reading that is not finite (NaN, +inf, -inf)
        counts as no reading: the cell keeps its prior (``initial_novelty``, or the
        memory's prior where ``memory_prior`` is on)."""
        if not np.isfinite(novelty):
            return float(self.prior_[cell])
        return MissionMemory.threshold_units(novelty, self.thresholds_)

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        if observation.novelty is None:
            raise UserError(
                f"ipp planner: the observation at {tuple(here)} has no novelty; "
                "ipp needs a novelty model (the pipeline flies the bootstrap planner first)"
            )
        z = self._units(observation.novelty, here)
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
        if route and len(self.remembered_[0]):
            target = self._remembered_target(here, energy, route)
            if target is not None:
                return step_towards(here, target)
        return route[1] if route else None

    def _remembered_target(self, here: Cell, energy: int, route: list[Cell]) -> Cell | None:
        """Boxed in: the reachable, unvisited cell the prior raised with the largest
        ``D - memory_travel_cost * d(here, .)``, if it beats the nearest unvisited cell
        (the end of ``route``); ties go to the nearer, then the first in row-major order."""
        rows, cols, values = self.remembered_
        to_here = np.abs(rows - here.row) + np.abs(cols - here.col)
        to_home = np.abs(rows - self.home_.row) + np.abs(cols - self.home_.col)
        ok = ~self.visited_[rows, cols] & (to_here + to_home <= energy)
        if not ok.any():
            return None
        score = np.where(ok, values - self.memory_travel_cost * to_here, -np.inf)
        best = score.max()
        tied = np.flatnonzero(score == best)
        i = int(tied[np.argmin(to_here[tied])])
        nearest = route[-1]
        plain = self.novelty_[nearest] - self.memory_travel_cost * manhattan(here, nearest)
        if not best > plain:
            return None
        return Cell(int(rows[i]), int(cols[i]))
