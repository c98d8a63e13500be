"""Stages, HDF5 files and the `fsr` command line (the only package that touches files)."""
