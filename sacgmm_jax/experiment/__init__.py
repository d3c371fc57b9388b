"""Experiments: configs, the host loop, sweeps, tables, checkpoints. Imported by nothing in
the package; `train.py` and `sweep.py` are its command lines.
  config       typed configs, YAML layers and overrides; `resolve` for both command lines
  caches       expert demos and fitted skills, cached on disk
  run          the host loop: chunk -> record -> evaluate -> NaN check, for one run or a group
  rundir       output directories that lock themselves and are never overwritten unasked
  cli          one-line errors for both command lines; --help's list of config keys
  sweep_spec   sweep specs: axes, cells (one compile each), selection
  sweep        running a spec: cells in vmapped groups, resume, reuse, compile-ahead
  tables       the paper's tables and learning curves from a finished sweep
  memory       how many runs of a cell fit in device memory
  checkpoint   orbax checkpoints of a run's state; a damaged newest one falls back to the one before
  distributed  several processes and hosts
  deploy       a run directory as a refine.policy.Policy
  play         a run's policy beside the base GMM, as a GIF
"""
