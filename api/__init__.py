"""contactlab's application: the use cases (services), jobs, and the HTTP and CLI adapters."""
