"""The simulation server: ground truth, noise, radio, scenarios and metrics (pure) plus its shell."""
