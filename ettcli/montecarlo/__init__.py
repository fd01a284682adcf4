"""The reference: the full system sampled (local threads or a Dask cluster), and validate: a map against it."""
