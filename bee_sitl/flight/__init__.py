"""Flight: the world process (``sim``), the onboard policy process (``onboard``, the
``bee-sitl fly`` command) and the launcher that runs them together (``launch``, the body of
``scripts/sitl.py``)."""
