"""Shared test configuration: the tests' own helpers (``helpers.py``) import from here."""
