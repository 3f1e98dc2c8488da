"""Ingestion worker: takes upload jobs, runs the core stages for a scene, hands crops to the
encoder and features to selection."""
