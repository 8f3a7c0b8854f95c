"""Control: the chosen trajectory → attitude + thrust setpoints (pure numpy)."""
