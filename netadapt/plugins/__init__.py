"""The registries and protocols every plugin kind goes through (models, tasks, oracles, executors), the one
Registry class behind them, and the import of user factories. They import nothing but the shared modules."""
