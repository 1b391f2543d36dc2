"""Pages a person opens in a browser: one self-contained HTML file each (issue 27).

=============  =================================================================================
module         holds
=============  =================================================================================
``margins``    ``margins --html``: a margin search's page; its section from a ``margins.json``
``fronts``     ``front --html``: the Pareto fronts' page; their section from a front report
``results``    ``report --html``: every committed result on one page (``results/index.html``)
=============  =================================================================================

The pieces every page is made of (tables that sort, cells that keep every digit, figures
inline, the page's head and its sort script) and the bench's own page are
:mod:`tunebench.reports.html`'s. Above margins, tuning and reports (a page of the committed
results shows all three), below the command line.
"""
