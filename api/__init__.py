"""The HTTP side of the rig: FastAPI routers (collector, later datasets and checkpoints) and the
operator web page. Nothing in the core packages imports this package."""
