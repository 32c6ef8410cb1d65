"""Layer 5: evaluation on the fixed test cases and the results cache."""
