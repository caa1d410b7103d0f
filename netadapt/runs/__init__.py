"""Run bookkeeping: the config tree and its loader, budgets, the run directory and its tables, checkpoints,
the directory lock, and bounded memory for long runs."""
