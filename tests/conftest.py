"""Suite-wide settings.

Hypothesis: no per-example deadline (the suite runs on loaded 2-core
machines, beside a running demo: a timing bound belongs in ``bench/``, not
in a property test), derandomized and without an example database, so a run
is repeatable and leaves nothing behind.
"""

from hypothesis import settings

settings.register_profile("racbot", deadline=None, derandomize=True, database=None)
settings.load_profile("racbot")
