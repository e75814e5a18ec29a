"""Suite-wide settings.

Hypothesis runs without its per-example deadline: this suite runs on shared 2-core machines next to
multi-process system tests, and speed is measured in benchmarks, never asserted in tests.
"""

import sys
from pathlib import Path

from hypothesis import settings

# tests/_shared: reference code used by tests in several directories (``from _shared.geometry import ...``)
sys.path.insert(0, str(Path(__file__).resolve().parent))

settings.register_profile("swarm", deadline=None)
settings.load_profile("swarm")
