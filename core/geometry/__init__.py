"""Geometric building blocks of the engine: dense grids and trilinear lookup, scene signed distance
fields, ray casting, nearest-neighbour queries and similarity Procrustes.

All functions take plain numpy / torch arrays (like trimesh). Units are metres; unless a docstring
says otherwise, points are in the world (scene) frame, z up for PROX scenes.

Submodules are imported lazily by their users (``from .geometry.grid import trilinear``) so that
importing this package stays cheap.
"""
