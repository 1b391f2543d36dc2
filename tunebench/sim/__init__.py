"""The batch simulator: many closed loops (scenario x controller x gains x plant) in one call.

=============  ==================================================================================
module         holds
=============  ==================================================================================
``batch``      :func:`simulate`, :func:`simulate_batch`, :class:`Member`, :class:`Result`; the
               member-per-thread (scalar) kernel, the reference the lane kernel is tested against
``lanes``      the lane kernel: blocks of members stepped together in SIMD lanes (exact and fast)
``metrics``    the error and effort statistics accumulated while simulating
=============  ==================================================================================

Imports the model and the controllers; nothing of the tuner or the reports.
"""
