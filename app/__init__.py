"""The application shell: the ``spherelabel`` console script's composition root and the demo.

It sits above every package (spherelabel, models, server, workers, experiments) and may import
any of them; none of them imports it.
"""
