"""The experiment application, built on the novelmap kernel.

Everything here turns single pipeline runs into experiments: matrices of runs
(``matrix``: axes, include/exclude, run names), the executors that run them
(``executors``: local process pool or Ray, per-run logs, FAILED markers),
summaries over seeds (``summary``), figures and ``report.md`` (``report``,
with ``path_render``), the novelty quality report (``novelty_eval``) and the
``matrix``/``summarize``/``report`` commands (``cli``).

It uses only the kernel's public API (``novelmap.run``/``run_pipeline``,
config, preflight, registry, results, records, grid, scoring, ...). The
kernel never imports this package at module level; ``novelmap.cli`` imports
it lazily, inside the commands that need it (``tests/test_layering.py``).
"""
