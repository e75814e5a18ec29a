"""Reference code shared by tests in different directories (the suite runs with ``--import-mode=importlib``, so a
test module imports these as ``from _shared.<module> import ...``; tests/conftest.py puts tests/ on the path)."""
