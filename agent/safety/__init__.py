"""Safety rules as pure checks: fence, limits, budgets, sensor faults."""
