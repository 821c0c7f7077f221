"""The lab bench: benchmarks, the simulated annotator, ablations and their report runners.

It imports the product (spherelabel, models, server, workers) and the product never imports it.
"""
