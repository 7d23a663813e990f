"""The simulation: the stage plan, the run loop (clock, substeps, checkpoints), frame outputs and sessions."""
