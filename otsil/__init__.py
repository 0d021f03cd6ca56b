"""otsil: silhouette-driven mesh deformation by optimal transport in image space.

Implements "Projective Shape Metamorphosis With Optimal Transport": render or
sample the source mesh into a 2D distribution, transport it to the target
silhouette's pixel distribution, lift the per-sample motions to vertex
velocities, integrate, repeat.
"""

from otsil import data, shapes
from otsil.camera import Camera, backproject, backprojection_matrices
from otsil.diffrast import (
    DiffRast,
    antialias,
    antialias_backward,
    opposite_vertices,
    silhouette_loss_and_gradient,
)
from otsil.distribution import coarsen_mask, coarsen_points, mask_to_points
from otsil.estimator import VelocityEstimator
from otsil.integrators import (
    INTEGRATORS,
    Adam,
    GradientDescent,
    Integrator,
    IntegratorSpec,
    LargeSteps,
    large_steps_matrix,
    make_integrator,
)
from otsil.io import atomic_path, load_mesh, read_mask, save_mesh, write_mask
from otsil.laplacian import cotangent_laplacian, dirichlet_energy, uniform_laplacian
from otsil.mesh import (
    Mesh,
    decimate,
    edges,
    face_areas,
    face_normals,
    normalize,
    subdivide,
    vertex_adjacency,
    vertex_face_adjacency,
)
from otsil.metrics import iou
from otsil.morph import IterationRecord, MorphResult, Refiner, StopRule, morph
from otsil.raster import (
    Fragments,
    MaskTopology,
    Raster,
    mask_topology,
    rasterize,
    rasterize_mask,
    rasterize_screen,
)
from otsil.remesh import RemeshOptions, image_edge_length, remesh, transfer
from otsil.strategies import (
    STRATEGIES,
    Centroids,
    Pixels,
    PixelsW1,
    PixelsW2,
    Samples,
    Strategy,
    Target,
    VelocityEstimate,
    Vertices,
    image_velocity,
    make_strategy,
    vertex_velocity,
)
from otsil.transport import (
    DualPotentials,
    TransportConvergenceWarning,
    TransportResult,
    plan_gradient,
    transport,
)
from otsil.w1 import MassReduction, common_mass_reduction, transport_w1

__version__ = "0.1.0"

__all__ = [
    "Adam",
    "Camera",
    "Centroids",
    "DiffRast",
    "DualPotentials",
    "Fragments",
    "GradientDescent",
    "INTEGRATORS",
    "Integrator",
    "IntegratorSpec",
    "MassReduction",
    "IterationRecord",
    "LargeSteps",
    "Mesh",
    "MorphResult",
    "Pixels",
    "PixelsW1",
    "PixelsW2",
    "Raster",
    "Refiner",
    "RemeshOptions",
    "STRATEGIES",
    "Samples",
    "StopRule",
    "Strategy",
    "Target",
    "TransportConvergenceWarning",
    "TransportResult",
    "VelocityEstimate",
    "VelocityEstimator",
    "Vertices",
    "antialias",
    "antialias_backward",
    "atomic_path",
    "backproject",
    "backprojection_matrices",
    "coarsen_mask",
    "coarsen_points",
    "common_mass_reduction",
    "cotangent_laplacian",
    "data",
    "decimate",
    "dirichlet_energy",
    "edges",
    "face_areas",
    "face_normals",
    "image_edge_length",
    "image_velocity",
    "iou",
    "large_steps_matrix",
    "load_mesh",
    "make_integrator",
    "make_strategy",
    "mask_to_points",
    "morph",
    "normalize",
    "opposite_vertices",
    "plan_gradient",
    "rasterize",
    "rasterize_mask",
    "rasterize_screen",
    "mask_topology",
    "MaskTopology",
    "read_mask",
    "remesh",
    "save_mesh",
    "shapes",
    "silhouette_loss_and_gradient",
    "subdivide",
    "transfer",
    "transport",
    "transport_w1",
    "uniform_laplacian",
    "vertex_adjacency",
    "vertex_face_adjacency",
    "vertex_velocity",
    "write_mask",
]
