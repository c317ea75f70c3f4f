"""Built-in backbone plugins: DINOv2 ViTs and CNNs for the backbone-swap baselines."""
