"""Tuning gains with Optuna, and the gate that checks them.

==============  =================================================================================
module          holds
==============  =================================================================================
``spec``        :class:`TuneSpec`: what a tune is asked to do (target, goal, storage, run, output),
                checked before anything is stored
``loop``        :func:`tune_controller`, :func:`run_tuning`: the batched ask-simulate-tell loop
``result``      :class:`TuneResult`: what a run found, the gains and front files, the table
``objective``   what a trial costs: the metric, the aggregate over loops, the effort limits
``spaces``      the search space of each controller's gains
``samplers``    the samplers (TPE with its caches, CMA-ES, GP, random, NSGA-II)
``storage``     opening storages and studies, the study's identity, the in-memory mirror
``workers``     many workers on one study: claims, heartbeats, the runs' records
``backends``    a worker's bulk writes, one module per kind of storage (generic, journal, RDB)
``studies``     ``tunebench studies``: listing and showing studies
``outputs``     where a tuned gains file goes (kept, replaced, candidate)
``pareto``      fronts of several objectives, the maths: front, knee, ``--pick``, hypervolume,
                the dominance statement
``fronts``      the front file, the figure of fronts, ``tunebench front``
``check``       ``tunebench check``: the CI gate that tuned gains beat the baselines
==============  =================================================================================

Imports the model, the controllers and the simulator; nothing of the reports.
"""
