import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent
for _p in (ROOT, TESTS):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))


@pytest.fixture(scope="session")
def anny_model():
    """The default body model, built once per test session (Anny's cache is warmed by make setup)."""
    from core.body import load_body_model

    return load_body_model("anny")
