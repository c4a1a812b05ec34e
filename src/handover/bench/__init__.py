"""Benchmarks: each prints figures and returns them as a dict (``handover bench ...``)."""
