"""The REST API: the app (``app``), its security and dependencies, schemas, and one router per resource."""
