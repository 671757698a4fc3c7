"""Torch networks, self-supervised triplet training and ONNX export (needs the `train` extra)."""
