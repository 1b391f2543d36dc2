"""What a person reads: the bench tables, the figures, the reproduction report.

=================  ==============================================================================
module             holds
=================  ==============================================================================
``bench``          ``tunebench bench``, ``simulate`` and ``scenarios``: tables and files
``robust``         Monte Carlo summaries: median, p95, worst, lost and diverged rates
``plots``          the figures (like the paper's Figs. 3-5), matplotlib only when drawing
``paper``          the paper's own numbers (Table 2, Fig. 3, headline claims)
``reproduction``   ``tunebench report``: the paper's comparison against ours, cell by cell
=================  ==============================================================================

Imports the model, the controllers and the simulator; nothing of the tuner.
"""
