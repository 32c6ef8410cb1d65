"""Layer 6: the paper reproduced: paper values, statistics, tables, claims, figures,
replays and the notebook runner."""
