"""Layer 4, the experiment platform: grids, the queue, workers, executors, results, progress,
export, merge and provenance, all through the database (tasrp.store)."""
