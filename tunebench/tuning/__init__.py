"""Tuning gains with Optuna, and the gate that checks them.

=============  ==================================================================================
module         holds
=============  ==================================================================================
``loop``       :func:`tune_controller`: the batched ask-simulate-tell loop, its result
``objective``  what a trial costs: the metric, the aggregate over loops, the effort limits
``spaces``     the search space of each controller's gains
``samplers``   the samplers (TPE with its caches, CMA-ES, GP, random, NSGA-II)
``storage``    opening storages and studies, the study's identity, the in-memory mirror
``workers``    many workers on one study: claims, heartbeats, bulk writes
``studies``    ``tunebench studies``: listing and showing studies
``outputs``    where a tuned gains file goes (kept, replaced, candidate)
``pareto``     fronts of several objectives: maths, the front file, the figure, ``front``
``check``      ``tunebench check``: the CI gate that tuned gains beat the baselines
=============  ==================================================================================

Imports the model, the controllers and the simulator; nothing of the reports.
"""
