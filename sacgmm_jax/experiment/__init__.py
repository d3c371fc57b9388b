"""Experiments: configs, the host loop, sweeps, tables, checkpoints. Imported by nothing in
the package; `train.py` and `sweep.py` are its command lines.
  config       typed configs, YAML layers and overrides; `resolve` for both command lines
  caches       expert demos and fitted skills, cached on disk
  run          the host loop: chunk -> record -> evaluate -> NaN check, for one run or a group
  sweep_spec   sweep specs: axes, cells (one compile each), selection
  sweep        running a spec: cells in vmapped groups, resume, reuse, compile-ahead
  tables       the paper's tables and learning curves from a finished sweep
  memory       how many runs of a cell fit in device memory
  checkpoint   orbax checkpoints of a run's state
  distributed  several processes and hosts
"""
