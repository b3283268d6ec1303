"""Evaluation of fitted results against ground truth: per-frame metrics, tables and plots
(method-spec E). ``fz eval --data DIR --results OUT_ROOT [--out DIR]``."""
