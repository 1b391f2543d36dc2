"""What a person reads: the bench tables, the figures, the reproduction report.

=================  ==============================================================================
module             holds
=================  ==============================================================================
``bench``          ``tunebench bench``: row sets, one batch, the finished bench and its files
``formats``        how a bench row is written: Table 2's layout, Markdown, CSV, JSON, who wins
``preflight``      what the commands refuse before simulating (trace size, output folder)
``html``           ``bench --html``: the whole bench as one self-contained HTML page
``simulate``       ``tunebench simulate``: one closed loop, its trace and plot
``listing``        ``tunebench scenarios``: every scenario that can be named
``robust``         Monte Carlo summaries: median, p95, worst, lost and diverged rates
``plots``          the figures (like the paper's Figs. 3-5), matplotlib only when drawing
``paper``          the paper's own numbers (Table 2, Fig. 3, headline claims)
``measurements``   what the reproduction report measures: Table 2's set-up, its variants, Fig. 3
``comparison``     the report's judgments: our measurements against the paper's numbers
``reproduction``   ``tunebench report``: the paper's comparison against ours, cell by cell
=================  ==============================================================================

Imports the model, the controllers and the simulator; nothing of the tuner.
"""
