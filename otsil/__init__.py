"""otsil: silhouette-driven mesh deformation by optimal transport in image space.

Implements "Projective Shape Metamorphosis With Optimal Transport": render or
sample the source mesh into a 2D distribution, transport it to the target
silhouette's pixel distribution, lift the per-sample motions to vertex
velocities, integrate, repeat.

The public names below are loaded on first use (PEP 562 module
``__getattr__``), so ``import otsil`` stays cheap: POT, numba, trimesh,
matplotlib and scikit-image are imported only by the functions that need them.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from typing import Any

__version__ = "0.1.0"

#: Public name -> the module that defines it. A name equal to its module's last
#: component (``data``, ``shapes``) is the submodule itself.
_EXPORTS: dict[str, str] = {
    # submodules
    "data": "otsil.data",
    "shapes": "otsil.shapes",
    # camera
    "Camera": "otsil.camera",
    "backproject": "otsil.camera",
    "backprojection_matrices": "otsil.camera",
    # the rasterization baseline
    "DiffRast": "otsil.diffrast",
    "antialias": "otsil.diffrast",
    "antialias_backward": "otsil.diffrast",
    "opposite_vertices": "otsil.diffrast",
    "silhouette_loss_and_gradient": "otsil.diffrast",
    # distributions
    "coarsen_mask": "otsil.distribution",
    "coarsen_points": "otsil.distribution",
    "mask_to_points": "otsil.distribution",
    # the velocity-estimator protocol every strategy implements
    "VelocityEstimator": "otsil.estimator",
    # integrators
    "INTEGRATORS": "otsil.integrators",
    "Adam": "otsil.integrators",
    "GradientDescent": "otsil.integrators",
    "Integrator": "otsil.integrators",
    "IntegratorSpec": "otsil.integrators",
    "LargeSteps": "otsil.integrators",
    "large_steps_matrix": "otsil.integrators",
    "make_integrator": "otsil.integrators",
    # files
    "atomic_path": "otsil.io",
    "load_mesh": "otsil.io",
    "read_mask": "otsil.io",
    "save_mesh": "otsil.io",
    "write_mask": "otsil.io",
    # Laplacians
    "cotangent_laplacian": "otsil.laplacian",
    "dirichlet_energy": "otsil.laplacian",
    "uniform_laplacian": "otsil.laplacian",
    # meshes
    "Mesh": "otsil.mesh",
    "decimate": "otsil.mesh",
    "edges": "otsil.mesh",
    "face_areas": "otsil.mesh",
    "face_normals": "otsil.mesh",
    "normalize": "otsil.mesh",
    "subdivide": "otsil.mesh",
    "vertex_adjacency": "otsil.mesh",
    "vertex_face_adjacency": "otsil.mesh",
    # metrics and the loop
    "iou": "otsil.metrics",
    "IterationRecord": "otsil.morph",
    "MorphResult": "otsil.morph",
    "Refiner": "otsil.morph",
    "StopRule": "otsil.morph",
    "morph": "otsil.morph",
    # rasterization
    "Fragments": "otsil.raster",
    "MaskTopology": "otsil.raster",
    "Raster": "otsil.raster",
    "mask_topology": "otsil.raster",
    "rasterize": "otsil.raster",
    "rasterize_mask": "otsil.raster",
    "rasterize_screen": "otsil.raster",
    # remeshing
    "RemeshOptions": "otsil.remesh",
    "image_edge_length": "otsil.remesh",
    "remesh": "otsil.remesh",
    "transfer": "otsil.remesh",
    # strategies
    "STRATEGIES": "otsil.strategies",
    "Centroids": "otsil.strategies",
    "Pixels": "otsil.strategies",
    "PixelsW1": "otsil.strategies",
    "PixelsW2": "otsil.strategies",
    "Samples": "otsil.strategies",
    "Strategy": "otsil.strategies",
    "Target": "otsil.strategies",
    "VelocityEstimate": "otsil.strategies",
    "Vertices": "otsil.strategies",
    "image_velocity": "otsil.strategies",
    "make_strategy": "otsil.strategies",
    "vertex_velocity": "otsil.strategies",
    # optimal transport (the sub-package otsil.ot)
    "DualPotentials": "otsil.ot",
    "MassReduction": "otsil.ot",
    "MultiscaleState": "otsil.ot",
    "TransportConvergenceWarning": "otsil.ot",
    "TransportResult": "otsil.ot",
    "choose_solver": "otsil.ot",
    "common_mass_reduction": "otsil.ot",
    "plan_gradient": "otsil.ot",
    "solve_multiscale": "otsil.ot",
    "transport": "otsil.ot",
    "transport_w1": "otsil.ot",
}

#: The public names that are submodules themselves.
_SUBMODULES = frozenset({"data", "shapes"})

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module_name = _EXPORTS.get(name)
    if module_name is None:
        # any submodule, as an eager package would have it after importing it:
        # ``otsil.render.shade`` works after a bare ``import otsil``
        if name.startswith("__") or importlib.util.find_spec(f"otsil.{name}") is None:
            raise AttributeError(f"module 'otsil' has no attribute {name!r}")
        module_name = f"otsil.{name}"
    module = importlib.import_module(module_name)
    value = getattr(module, name) if name in _EXPORTS and name not in _SUBMODULES else module
    globals()[name] = value  # later look-ups bypass __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


class _Package(types.ModuleType):
    """The package's module type: public functions win over same-named submodules.

    Importing a submodule binds it as an attribute of its package. A public
    function that shares its module's name (``otsil.morph`` in ``otsil/morph.py``)
    would then be shadowed by its module once that is loaded lazily, where an
    eager package bound the function last. Here the function is bound instead.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if (
            isinstance(value, types.ModuleType)
            and name not in _SUBMODULES
            and _EXPORTS.get(name) == value.__name__
            and hasattr(value, name)
        ):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
