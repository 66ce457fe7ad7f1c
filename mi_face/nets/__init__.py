"""PyTorch networks; the only part of mi_face that imports torch."""
