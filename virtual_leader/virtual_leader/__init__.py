"""Virtual leader node: reference pose and preview with injectable dropouts, ground truth for evaluation."""
