"""The engine imports and runs with bpy absent, and no module under core/ imports bpy."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_no_core_module_imports_bpy():
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "core").rglob("*.py")
                 if re.search(r"^\s*(import bpy|from bpy)", p.read_text(), re.M)]
    assert offenders == []


@pytest.mark.slow
def test_core_imports_with_bpy_blocked():
    code = (
        "import sys, pkgutil, importlib; sys.modules['bpy'] = None\n"
        "import core\n"
        "names = [m.name for m in pkgutil.walk_packages(core.__path__, 'core.')]\n"
        "for n in names: importlib.import_module(n)\n"
        "from core.body import load_body_model; m = load_body_model('anny'); m()\n"
        "print(len(names))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.strip().splitlines()[-1]) > 5


def test_core_uses_relative_imports_only():
    bad = [str(p.relative_to(ROOT)) for p in (ROOT / "core").rglob("*.py")
           if re.search(r"^\s*(from|import) core\b", p.read_text(), re.M)]
    assert bad == []
