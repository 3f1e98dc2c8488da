"""ovsg: open-vocabulary 3D scene graphs as a service.

Subpackages: ``common`` (settings, schemas, store, jobs, gRPC helpers shared by every service),
one package per service (``encoder``, ``ingestion``, ``selection``, ``query``), ``embedded``
(the single-process ``ovsg serve`` composition) and ``v1`` (generated protobuf stubs).
"""

__version__ = "0.1.0"
