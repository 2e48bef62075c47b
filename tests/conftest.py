"""The project's tests use the fixtures users get: the heli-sitl pytest plugin
(helisitl/run/pytest_plugin.py, registered by the package's ``pytest11`` entry point) provides
``heli``, ``heli_inprocess``, ``sitl``, ``module_sitl`` and ``udp_port``, and marks every test on
real processes ``slow`` (``pytest -m "not slow"`` is the quick loop)."""
