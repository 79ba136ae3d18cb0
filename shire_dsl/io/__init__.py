"""Read and write: the run-directory layout, the artifact formats (.pt table, BIF), and the
one atomic-write helper every writer goes through. Nothing here knows about training."""
