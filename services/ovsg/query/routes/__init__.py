"""REST routers, one per resource: scenes (intake, status, objects, exports), search, health."""
