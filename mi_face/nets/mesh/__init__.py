"""Mesh autoencoders on a fixed face topology: quadric-error sampling, Chebyshev and FeaStNet
convolutions, CoMA, the multi-scale FeaStNet AE/VAE, the locally weighted AE, a PCA baseline.

    from mi_face.nets.mesh import generate, MeshAEConfig, train, evaluate, sample
    ds = generate(builtin_model(), identities=60); ds.save("meshes.npz")
    train(MeshAEConfig(data="meshes.npz", model="coma", latent=16, out="coma"))

`mi_face.nets.mesh.fit` uses a trained decoder as the shape model of fitting (it starts
Dr.Jit, so it is not imported here).
"""

from .data import MeshDataset, face_mesh, generate
from .local_weights import local_weights
from .models import GraphAE, LocallyWeightedAE, PCAModel
from .sampling import MeshHierarchy, decimate, mesh_hierarchy
from .train import (
    MeshAEConfig,
    Trained,
    evaluate,
    interpolate_part,
    load_trained,
    sample,
    train,
)

__all__ = ["GraphAE", "LocallyWeightedAE", "MeshAEConfig", "MeshDataset", "MeshHierarchy",
           "PCAModel", "Trained", "decimate", "evaluate", "face_mesh", "generate",
           "interpolate_part", "load_trained", "local_weights", "mesh_hierarchy", "sample",
           "train"]
