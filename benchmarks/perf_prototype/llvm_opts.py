"""``PERF2_LLVM_OPTS`` (space-separated LLVM options, e.g. ``-force-vector-width=8``) handed to
llvmlite before the first compile; nothing when unset. (The prototype's original module was not
shipped with it; this is what its imports ask of it.)"""

import os

import llvmlite.binding as llvm

for _opt in os.environ.get("PERF2_LLVM_OPTS", "").split():
    llvm.set_option("", _opt)
