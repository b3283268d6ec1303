"""Headless batch fitting: ``blender -b -P batch_fit.py -- ...`` or ``python batch_fit.py -- ...``.

Not implemented yet (the Blender extension issue fills it in); until then use ``fz fit``.
"""
import sys

if __name__ == "__main__":
    print("batch_fit.py: not implemented yet; use `fz fit` (see README)", file=sys.stderr)
    sys.exit(1)
