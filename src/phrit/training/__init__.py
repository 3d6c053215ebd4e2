"""Training without the entry point: the objectives and losses the tasks optimise, the
Lightning callbacks, diagnostics, run folders and log quieting."""
