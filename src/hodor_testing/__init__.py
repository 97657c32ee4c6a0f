"""Test support: made-up LeRobot datasets (`toy_dataset`) and slot-tree caches (`synthetic_cache`) for the tests and
the timing scripts. No package of the product imports it (import-linter's contracts, pyproject.toml)."""
