"""The HTTP adapter: the FastAPI app, its routes, dependencies, schemas, error map and web UI."""
