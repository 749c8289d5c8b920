"""novelmap built-in plugin: planners.

Six online planners, all under the same energy rules (``energy.py``) and
mission bookkeeping (``base.py``):

* ``ipp`` - the potential-field informative path planner (``ipp.py``);
* ``big_lawnmower`` - one sweep over the whole site across missions;
* ``small_lawnmower`` - the largest sweep around home one mission affords
  (also the bootstrap planner of the first mission);
* ``random_walk`` - random moves to unvisited neighbours;
* ``oracle`` - greedy collector that knows every cell's novelty;
* ``tour`` - an orienteering tour on what the drone knows, solved with PyVRP
  (``tour.py``, ``tour_solver.py``).
"""
