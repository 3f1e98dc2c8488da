"""Code every service shares: settings, schemas, errors, the store and its key layout, the job
bus, gRPC helpers and the typed interfaces services use to call each other."""
