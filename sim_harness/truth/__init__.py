"""Ground-truth plumes of the harness: physics the agent does not model."""
