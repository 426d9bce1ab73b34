"""Tests of the page writers on small fixture runs (tests/fixtures.py), against pages kept in
tests/expected/."""
