"""PyTorch networks trained through the Dr.Jit decoder (MoFA), and their data and training.

The backend starts before any of these modules imports torch, so that torch's OpenMP runtime
loads with OMP_WAIT_POLICY=PASSIVE (see `mi_face.nets.threads`).
"""

from ..backend import init as _init_backend

_init_backend()
