"""hdpt — a dynamic heavy-duty powertrain simulator.

The package is layered so that the physics knows nothing of files:

* ``hdpt.config``   pydantic models of the YAML files (the configuration contract);
* ``hdpt.compile`` turns validated configuration into flat SI arrays (``Params``);
* ``hdpt.model``  one module per physical component, numba-compiled functions;
* ``hdpt.sim``    the time-stepping kernel and the Python driver around it;
* ``hdpt.io``     the only modules that write files (summary JSON, MCAP log);
* ``hdpt.api``    the Python API the CLI and the tests call.
"""

__version__ = "0.5.0"
