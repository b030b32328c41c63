"""The five services of the pipeline; each imports ``shared`` (and ``database`` where it reads it),
never another service."""
