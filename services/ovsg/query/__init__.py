"""The query service: the public REST API (upload intake, scene status, objects, text search,
exports) and the gRPC ``Query`` service, both ranking with :mod:`ovsg.query.search`."""
