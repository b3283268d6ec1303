"""Evaluation of fitted results against ground truth: per-frame metrics, tables and plots
(docs/method.md, section E). ``fz eval --data DIR --results OUT_ROOT [--out DIR]``."""
