"""Layer 1: the simulator: configuration, actions, test cases, ORCA, reward, the vectorised
environment, episode metrics and the one episode loop."""
