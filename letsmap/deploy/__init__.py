"""Using a trained model outside training: BEV predictors (PyTorch, ONNX Runtime), ONNX export, BEV video."""
