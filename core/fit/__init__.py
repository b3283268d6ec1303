"""Fitting: data terms, priors and the staged optimisation of a body model to an RGB-D frame."""
