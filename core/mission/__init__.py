"""The mission as steps over a frozen state.

Each step is a function of the run's components (``base.Components``, built
once by ``build.build_components``) and a ``base.MissionState``, returning
what it made and the next state; no step keeps anything on an object, and
none calls back into its caller:

==============  ====================================================================
``plan``        who flies mission N, from where, with what thresholds and memory
``fly``         what the drone observes at a cell; a mission flown on the survey
``select``      which cells are annotated (the acquisition rule), the labelled pool
``learn``       retrain, refit the novelty estimator, rescore (``calibrate``,
                ``evaluate`` within)
``calibrate``   alpha and beta for the current model
``evaluate``    mIoU on the evaluation map, the survey's novelty map
``commit``      the record, maps and resume state into the run directory
``restore``     the state after mission N read back (resume, the service)
``run``         ``run_pipeline``: the steps composed, mission after mission
==============  ====================================================================

The folder's other modules are what the steps compute with: the flight
rules (``flight``), start cells (``starts``), the loop's side of annotation
(``annotation``), the shared forward pass, map scoring and evaluation
(``shared_forward``, ``scoring``, ``evaluation``, ``metrics``), thresholds
(``calibration``), heatmap statistics (``heatmap``) and seeds (``seeding``).

``novelmap run`` composes them in ``run.run_mission``; the planner service
(``novelmap.serve.sessions``) composes the same steps one request at a time.
"""
