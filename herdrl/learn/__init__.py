"""Layer 4: training: the DQN-style trainer and its update steps."""
