"""gcrafter: GeometryCrafter training, data preparation, inference and evaluation.

The source folder is ``src/gc`` but the import name is ``gcrafter``: ``gc`` is CPython's built-in
garbage-collector module and always shadows a package of that name.
"""

__version__ = "0.1.0"
