"""Layer 3: what acts in the simulator: observation rows, the value policy over a model,
the ORCA robot, checkpoint files, the authors' release and where checkpoints live."""
