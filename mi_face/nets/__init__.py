"""PyTorch networks trained through the Dr.Jit decoder (MoFA), and their data and training.

The backend prepares the environment before any of these modules imports torch, so that
torch's OpenMP runtime loads with OMP_WAIT_POLICY=PASSIVE (see `mi_face.nets.threads`).
"""

from ..backend import prepare_torch as _prepare_torch

_prepare_torch()
