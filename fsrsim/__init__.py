"""fsrsim: GNSS forward-scatter radar simulation and crossing-time estimation.

Pure computation lives here (arrays in, arrays out); files, HDF5 and the command
line live in the ``pipeline`` package.
"""

__version__ = "0.1.0"
