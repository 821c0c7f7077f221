"""Benchmarks: each measures the product against an anchor library in the same run."""
