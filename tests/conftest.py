# Shared fixtures; tests/ on sys.path so the helper modules (test_data_fakes, cache_helpers,
# lightning_helpers) import by name in any pytest import mode.
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

TESTS = str(Path(__file__).resolve().parent)
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)


@pytest.fixture
def nobody_reachable_dir():
    """A fresh folder directly under /tmp, mode 0755, that uid nobody can enter (pytest's tmp_path lies
    below a 0700 folder); afterwards every folder in it is made writable again and it is removed."""
    base = Path(tempfile.mkdtemp(prefix="fg-ro-", dir="/tmp"))
    os.chmod(base, 0o755)
    yield base
    for d in [base, *base.rglob("*")]:
        if d.is_dir():
            os.chmod(d, 0o755)
    shutil.rmtree(base)
