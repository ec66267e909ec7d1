"""The test suite's support code, reached by tests only through the fixtures of the root
``conftest.py`` (never imported by a test module)."""
