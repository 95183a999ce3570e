"""Per-object work in worker processes: this machine's process pool (pool) or Ray
(ray_backend), chosen by the `workers.backend` key, with results in input order that never
depend on the backend nor the number of workers. Part of the shared core: it imports nothing
else of l2g, and config holds its section.
"""
