"""Blender glue: registration, properties, panels, preferences. Converts, never computes."""
