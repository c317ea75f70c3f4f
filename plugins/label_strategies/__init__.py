"""Built-in label-selection strategies: ``random`` (the recipe's fraction mode), ``spread`` (evenly in time per
sequence) and ``k_center`` (greedy k-center on a pretrained pathway's pooled features)."""
