"""The shipped mission files, as the package data of ``gcs.missions``.

pyproject.toml maps this directory to ``gcs.missions``, so an installed ground station finds
the files with importlib.resources (:func:`gcs.bundled.missions_dir`) and this directory stays
their one copy. Nothing to import here.
"""
