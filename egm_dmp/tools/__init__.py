"""Benchmarks, the UDP echo reference, process helpers for demos and tests, and the
configuration reference generator.
"""
