"""Suite-wide settings.

Hypothesis runs without its per-example deadline: this suite runs on shared 2-core machines next to
multi-process system tests, and speed is measured in benchmarks, never asserted in tests.
"""

from hypothesis import settings

settings.register_profile("swarm", deadline=None)
settings.load_profile("swarm")
