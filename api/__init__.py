"""contactlab's application: services (the use cases), jobs, and the HTTP and command-line adapters."""
