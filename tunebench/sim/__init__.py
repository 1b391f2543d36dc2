"""The batch simulator: many closed loops (scenario x controller x gains x plant) in one call.

=============  ==================================================================================
module         holds
=============  ==================================================================================
``batch``      :func:`simulate`, :func:`simulate_batch`, :class:`Member`, :class:`Result`,
               :class:`Abort`; packing the members into the kernels' arrays (``pack``)
``common``     what both kernels share: the packed arrays (``Packed``), the rig state, the trace
               columns, the divergence test and its reasons
``scalar``     the member-per-thread kernel ("scalar" mode), the reference the lane kernel is
               tested against
``lanes``      the lane kernel: blocks of members stepped together in SIMD lanes (exact, fast)
``blocks``     the lane kernel's Python side: which members share a block, the blocks' runner
``driver``     stepping the kernels' runners chunk by chunk, with an abort rule between chunks
``metrics``    the error and effort statistics accumulated while simulating
=============  ==================================================================================

Imports the model and the controllers; nothing of the tuner or the reports.
"""
