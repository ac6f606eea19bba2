"""First-party implementations of the workbench extension points (registered via entry points)."""
