"""fsrsim: GNSS forward-scatter radar simulation and crossing-time estimation.

Pure computation lives here (arrays in, arrays out); files, HDF5 and the command
line live in the ``pipeline`` package.
"""

import os

# numba's OpenMP threading layer: idle threads sleep instead of spinning (GOMP's default is
# to spin). On a machine whose cores other processes share, spinning threads take the time
# slices the working ones need: the parallel kernels ran at 34 Msps with two threads
# against 470 with this setting (benchmarks/bench_synth.py's kernels, 2 cores, one other
# busy process). Read when the OpenMP runtime starts; a caller's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
