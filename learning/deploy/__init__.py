"""A trained agent in use: the learned controller, checkpoint integrity, ONNX export and runtime."""
