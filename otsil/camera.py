"""Cameras: world points to pixel positions, their Jacobian, and back.

Pixel convention, used everywhere in otsil: image coordinates are in pixel
units with x to the right and y down; pixel (row ``i``, column ``j``) has its
centre at ``(j + 0.5, i + 0.5)``. A point at ``(u, v)`` lies in pixel
``(floor(v), floor(u))``.

Camera frame: x right, y down, z forward (depth). A perspective camera maps a
camera-frame point ``(X, Y, Z)`` to ``(f X / Z + cx, f Y / Z + cy)``; an
orthographic one to ``(s X + cx, s Y + cy)``. Depth is ``Z`` in both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from otsil.errors import BehindCameraError

__all__ = [
    "Camera",
    "backproject",
    "backprojection_matrices",
    "LIFT_MODES",
    "DEFAULT_LIFT",
    "GLCamera",
    "PyTorch3DCamera",
    "opengl_matrices",
    "pytorch3d_camera",
]

LIFT_MODES = ("pinv", "transpose")
#: How image-space velocities become world-space ones unless told otherwise.
#: ``"pinv"`` (J⁺ δu, the minimal world motion that moves the projection by
#: δu) keeps the step size in pixels meaningful whatever the depth and focal
#: length; ``"transpose"`` (Jᵀ δu) is the chain rule and gives true gradients.
DEFAULT_LIFT: Literal["pinv", "transpose"] = "pinv"

#: Default viewing distance and vertical field of view: a unit bounding sphere
#: at the origin seen from (0, 0, 3.5) spans 2·asin(1/3.5) ≈ 33° of a 40° view.
DEFAULT_DISTANCE = 3.5
DEFAULT_FOV = 40.0


def _resolution(resolution: int | tuple[int, int]) -> tuple[int, int]:
    try:
        w, h = (resolution, resolution) if np.isscalar(resolution) else resolution
        ok = int(w) == w and int(h) == h and w >= 1 and h >= 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or isinstance(w, bool | str) or isinstance(h, bool | str):
        raise ValueError(f"resolution must be a positive int or (W, H), got {resolution!r}")
    return int(w), int(h)


def _point(value, name: str) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        p = np.empty(0)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z), got {value!r}")
    return p


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole (perspective) or orthographic camera with square pixels.

    Parameters
    ----------
    rotation : ndarray, shape (3, 3)
        World-to-camera rotation; its rows are the camera's right, down and
        forward axes in world coordinates.
    eye : ndarray, shape (3,)
        Camera centre in world coordinates (for an orthographic camera, the
        origin of depth).
    resolution : (W, H)
        Image width and height in pixels.
    focal : float
        Perspective: focal length in pixels. Orthographic: pixels per world unit.
    principal : (cx, cy)
        Pixel position of the optical axis; defaults to the image centre.
    orthographic : bool
        Parallel projection instead of perspective.
    near : float
        Points with depth at or below ``near`` cannot be projected (perspective only).

    Examples
    --------
    >>> cam = Camera.look_at((0, 0, 3), resolution=64)
    >>> uv, depth = cam.project([[0.0, 0.0, 0.0]])
    >>> uv.tolist(), depth.tolist()
    ([[32.0, 32.0]], [3.0])
    """

    rotation: np.ndarray
    eye: np.ndarray
    resolution: tuple[int, int]
    focal: float
    principal: tuple[float, float] | None = None
    orthographic: bool = False
    near: float = 1e-6

    def __post_init__(self) -> None:
        try:
            r = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        except (TypeError, ValueError):
            r = np.full((3, 3), np.nan)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0:
            raise ValueError(
                "rotation must be a proper orthonormal 3x3 matrix (rows: the camera's right, "
                "down and forward axes); build cameras with Camera.look_at"
            )
        eye = _point(self.eye, "camera position (eye)")
        focal = self.focal
        if isinstance(focal, bool) or not isinstance(focal, int | float | np.number):
            raise ValueError(f"focal must be a positive number, got {focal!r}")
        if not (np.isfinite(self.focal) and self.focal > 0):
            raise ValueError(f"focal must be a positive number, got {self.focal}")
        w, h = _resolution(self.resolution)
        pp = (w / 2.0, h / 2.0) if self.principal is None else tuple(map(float, self.principal))
        r.setflags(write=False)
        eye.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "eye", eye)
        object.__setattr__(self, "resolution", (w, h))
        object.__setattr__(self, "principal", pp)
        object.__setattr__(self, "focal", float(self.focal))

    # -- construction ---------------------------------------------------------
    @classmethod
    def look_at(
        cls,
        eye,
        target=(0.0, 0.0, 0.0),
        up=(0.0, 1.0, 0.0),
        fov: float = DEFAULT_FOV,
        resolution: int | tuple[int, int] = 512,
        orthographic: bool = False,
        extent: float | None = None,
    ) -> Camera:
        """Camera at ``eye`` looking at ``target`` with ``up`` pointing up in the image.

        Parameters
        ----------
        fov : float
            Vertical field of view in degrees (perspective).
        extent : float, optional
            Orthographic only: world height covered by the image; defaults to
            the height a perspective camera with ``fov`` covers at ``target``.
        """
        eye, target, up = _point(eye, "eye"), _point(target, "target"), _point(up, "up")
        forward = target - eye
        dist = np.linalg.norm(forward)
        if dist == 0:
            raise ValueError("eye and target coincide; the camera has no viewing direction")
        forward /= dist
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-12:
            raise ValueError("up is parallel to the viewing direction; pick another up vector")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        w, h = _resolution(resolution)
        if (
            isinstance(fov, bool)
            or not isinstance(fov, int | float | np.number)
            or not 0 < fov < 180
        ):
            raise ValueError(f"fov must be in (0, 180) degrees, got {fov}")
        half = np.tan(np.radians(fov) / 2)
        if orthographic:
            extent = 2 * dist * half if extent is None else float(extent)
            focal = h / extent
        else:
            focal = (h / 2) / half
        return cls(np.stack([right, down, forward]), eye, (w, h), focal, orthographic=orthographic)

    @classmethod
    def default(cls, resolution: int | tuple[int, int] = 512, view: str = "front") -> Camera:
        """The view otsil uses unless told otherwise, framing a normalised mesh.

        ``view`` is one of ``front`` (+z, the benchmark models face +z),
        ``back``, ``left``, ``right``, ``top``, ``bottom``.
        """
        d = DEFAULT_DISTANCE
        views = {
            "front": ((0, 0, d), (0, 1, 0)),
            "back": ((0, 0, -d), (0, 1, 0)),
            "right": ((d, 0, 0), (0, 1, 0)),
            "left": ((-d, 0, 0), (0, 1, 0)),
            "top": ((0, d, 0), (0, 0, -1)),
            "bottom": ((0, -d, 0), (0, 0, 1)),
        }
        if view not in views:
            raise ValueError(f"unknown view {view!r}; choose one of {', '.join(views)}")
        eye, up = views[view]
        return cls.look_at(eye, up=up, fov=DEFAULT_FOV, resolution=resolution)

    def with_resolution(self, resolution: int | tuple[int, int]) -> Camera:
        """The same view at another resolution: vertical field of view and relative axis kept."""
        w, h = _resolution(resolution)
        sx, sy = w / self.resolution[0], h / self.resolution[1]
        cx, cy = self.principal
        return Camera(
            self.rotation,
            self.eye,
            (w, h),
            self.focal * sy,
            (cx * sx, cy * sy),
            self.orthographic,
            self.near,
        )

    # -- projection -----------------------------------------------------------
    @property
    def width(self) -> int:
        """Image width W in pixels."""
        return self.resolution[0]

    @property
    def height(self) -> int:
        """Image height H in pixels."""
        return self.resolution[1]

    def to_camera(self, points) -> np.ndarray:
        """World points (N, 3) to camera-frame points (N, 3)."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        return _apply3(p - self.eye, self.rotation)

    def _check_depth(self, z: np.ndarray) -> None:
        if not self.orthographic and z.size and z.min() <= self.near:
            n = int(np.count_nonzero(z <= self.near))
            raise BehindCameraError(
                f"{n} points lie at or behind the camera (depth <= {self.near:g}); "
                "move the camera back or normalise the mesh"
            )

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions and depths of world points.

        Returns
        -------
        uv : ndarray, shape (N, 2)
            Pixel positions (x right, y down, pixel centres at half-integers).
        depth : ndarray, shape (N,)
            Camera-frame z.

        Raises
        ------
        BehindCameraError
            (a ``ValueError``) If a point lies at or behind a perspective camera.
        """
        pc = self.to_camera(points)
        z = pc[:, 2]
        self._check_depth(z)
        cx, cy = self.principal
        if self.orthographic:
            uv = self.focal * pc[:, :2]
        else:
            uv = self.focal * pc[:, :2] / z[:, None]
        uv += (cx, cy)
        return uv, z

    def jacobian(self, points) -> np.ndarray:
        """Derivative of pixel position with respect to world position, (N, 2, 3).

        For the perspective camera, with camera-frame point (X, Y, Z) and
        rotation rows r₀, r₁, r₂:
        ``∂u/∂p = f/Z (r₀ − X/Z r₂)``, ``∂v/∂p = f/Z (r₁ − Y/Z r₂)``.
        """
        return self.project_jacobian(points)[2]

    def project_jacobian(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`project` and :meth:`jacobian` of the same points in one pass.

        Returns
        -------
        uv : ndarray, shape (N, 2)
        depth : ndarray, shape (N,)
        jac : ndarray, shape (N, 2, 3)
            The values of :meth:`project` and :meth:`jacobian`, bit for bit.

        Raises
        ------
        BehindCameraError
            As :meth:`project`.
        """
        from otsil._raster_loops import project_points  # numba: loaded on first use

        p = np.ascontiguousarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        n = len(p)
        uv, depth, jac = np.empty((n, 2)), np.empty(n), np.empty((n, 2, 3))
        cx, cy = self.principal
        eye = np.ascontiguousarray(self.eye, dtype=np.float64)
        rot = np.ascontiguousarray(self.rotation, dtype=np.float64)
        project_points(p, eye, rot, self.focal, cx, cy, self.orthographic, uv, depth, jac)
        self._check_depth(depth)
        return uv, depth, jac

    def unproject(self, uv, depth) -> np.ndarray:
        """World points whose projection is ``uv`` (N, 2) at camera depth ``depth`` (N,)."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(depth, dtype=np.float64)
        cx, cy = self.principal
        xy = (uv - (cx, cy)) / self.focal
        if not self.orthographic:
            xy = xy * z[:, None]
        pc = np.column_stack([xy, z])
        return _apply3(pc, self.rotation.T) + self.eye

    def push_forward(self, points, vectors) -> np.ndarray:
        """Image-space motion (N, 2) of world ``points`` moving with velocity ``vectors`` (N, 3).

        The first-order change of pixel position, ``J v``: the inverse direction
        of :meth:`backproject`.
        """
        v = np.asarray(vectors, dtype=np.float64)
        return np.einsum("nij,nj->ni", self.jacobian(points), v)

    def backproject(self, points, duv, mode: Literal["pinv", "transpose"] = DEFAULT_LIFT):
        """Map image-space vectors ``duv`` (N, 2) at world ``points`` (N, 3) to world space.

        See :func:`backproject`.
        """
        return backproject(self.jacobian(points), duv, mode)

    # -- other libraries' conventions ----------------------------------------
    def to_opengl(self, near: float = 0.1, far: float = 100.0, y_down: bool = False) -> GLCamera:
        """Projection and view matrices in OpenGL's (and nvdiffrast's) clip-space convention.

        See :func:`opengl_matrices`.
        """
        return opengl_matrices(self, near, far, y_down)

    def to_pytorch3d(self) -> PyTorch3DCamera:
        """PyTorch3D's R, T, focal length and principal point (NDC) for this camera.

        See :func:`pytorch3d_camera`.
        """
        return pytorch3d_camera(self)

    def __repr__(self) -> str:
        kind = "orthographic" if self.orthographic else "perspective"
        return (
            f"Camera({kind}, eye={self.eye.round(4).tolist()}, resolution={self.resolution}, "
            f"focal={self.focal:.4g})"
        )


def _apply3(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``points @ matrix.T`` for (N, 3) points; column sums beat BLAS's overhead on N×3 inputs."""
    return (
        points[:, 0:1] * matrix[:, 0]
        + points[:, 1:2] * matrix[:, 1]
        + points[:, 2:3] * matrix[:, 2]
    )


def backprojection_matrices(
    jac: np.ndarray, mode: Literal["pinv", "transpose"] = DEFAULT_LIFT
) -> np.ndarray:
    """The (N, 3, 2) matrices that take image-space vectors to world space, the paper's C^{-T}.

    Parameters
    ----------
    jac : ndarray, shape (N, 2, 3)
        Projection Jacobians from :meth:`Camera.jacobian`.
    mode : {"pinv", "transpose"}
        ``"transpose"``: ``Jᵀ``, the chain rule. Applied to ∂W/∂u it gives the
        exact gradient ∂W/∂p.
        ``"pinv"``: ``J⁺ = Jᵀ (J Jᵀ)⁻¹``, the smallest world motion whose
        projection moves by a given image vector (to first order). It
        differs from Jᵀ by the 2×2 factor ``(J Jᵀ)⁻¹`` ≈ (depth / focal)² near
        the image centre. This is the default (:data:`DEFAULT_LIFT`): a step
        measured in pixels moves points by that many pixels whatever their depth.

    Returns
    -------
    ndarray, shape (N, 3, 2)
    """
    jac = np.asarray(jac, dtype=np.float64)
    if mode == "transpose":
        return np.swapaxes(jac, 1, 2).copy()
    if mode == "pinv":
        j0, j1 = jac[:, 0], jac[:, 1]  # elementwise: batched 2×3 matmuls are slow in numpy
        a = np.einsum("nk,nk->n", j0, j0)
        b = np.einsum("nk,nk->n", j0, j1)
        d = np.einsum("nk,nk->n", j1, j1)
        det = a * d - b * b
        out = np.empty((len(jac), 3, 2))
        out[:, :, 0] = (d[:, None] * j0 - b[:, None] * j1) / det[:, None]
        out[:, :, 1] = (a[:, None] * j1 - b[:, None] * j0) / det[:, None]
        return out
    raise ValueError(f"mode must be one of {LIFT_MODES}, got {mode!r}")


def backproject(jac: np.ndarray, duv, mode: Literal["pinv", "transpose"] = DEFAULT_LIFT):
    """Map image-space vectors ``duv`` (N, 2) to world space with ``jac`` (N, 2, 3).

    See :func:`backprojection_matrices` for the two modes.
    """
    duv = np.asarray(duv, dtype=np.float64)
    return np.einsum("nkc,nc->nk", backprojection_matrices(jac, mode), duv)


# -- conversions to other renderers' conventions ----------------------------------
#: otsil's camera frame (x right, y down, z forward) to OpenGL's eye space (x right,
#: y up, the camera looking down -z) and to PyTorch3D's view space (x left, y up,
#: z forward): both are a flip of two axes, a rotation by 180 degrees.
_TO_GL_EYE = np.diag([1.0, -1.0, -1.0])
_TO_P3D_VIEW = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True, eq=False)
class GLCamera:
    """A camera as OpenGL / nvdiffrast matrices (column vectors): ``clip = P V [p, 1]``.

    Attributes
    ----------
    projection : ndarray, shape (4, 4)
        Eye space to clip space.
    view : ndarray, shape (4, 4)
        World to eye space (x right, y up, looking down −z).
    resolution : (W, H)
        The image size the matrices map onto ``[−1, 1]²``.
    y_down : bool
        Whether clip y was negated so that image row 0 is otsil's top row (see
        :func:`opengl_matrices`).
    """

    projection: np.ndarray
    view: np.ndarray
    resolution: tuple[int, int]
    y_down: bool

    @property
    def mvp(self) -> np.ndarray:
        """``projection @ view``, the matrix to give the vertex positions (world, model = I)."""
        return self.projection @ self.view

    def clip(self, points) -> np.ndarray:
        """Homogeneous clip coordinates (N, 4) of world points (N, 3): what nvdiffrast takes.

        nvdiffrast's ``rasterize`` wants float32 ``(1, N, 4)``; convert with
        ``torch.from_numpy(c.astype(np.float32))[None]``.
        """
        p = np.asarray(points, dtype=np.float64)
        return np.column_stack([p, np.ones(len(p))]) @ self.mvp.T


@dataclass(frozen=True, eq=False)
class PyTorch3DCamera:
    """A camera in PyTorch3D's conventions, as plain numpy arrays.

    PyTorch3D maps world points (row vectors) to its view space by
    ``X_view = X_world @ R + T`` (view: +X left, +Y up, +Z forward), then to
    NDC by ``x = fx X/Z + px``, ``y = fy Y/Z + py`` (``OrthographicCameras``:
    ``fx X + px``), with the shorter image side spanning ``[−1, 1]``; its
    screen space has (0, 0) at the top-left corner of the top-left pixel.

    Attributes
    ----------
    R : ndarray, shape (3, 3)
    T : ndarray, shape (3,)
    focal_length : (fx, fy)
        In NDC units (``in_ndc=True``).
    principal_point : (px, py)
        In NDC units.
    image_size : (H, W)
        PyTorch3D's order.
    orthographic : bool
        Use ``OrthographicCameras`` rather than ``PerspectiveCameras``.
    """

    R: np.ndarray
    T: np.ndarray
    focal_length: tuple[float, float]
    principal_point: tuple[float, float]
    image_size: tuple[int, int]
    orthographic: bool

    def kwargs(self) -> dict:
        """Keyword arguments for ``PerspectiveCameras`` / ``OrthographicCameras`` (batch of one).

        Plain nested lists, which those constructors turn into tensors:
        ``PerspectiveCameras(**cam.kwargs(), device=...)``.
        """
        return {
            "R": [self.R.tolist()],
            "T": [self.T.tolist()],
            "focal_length": [list(self.focal_length)],
            "principal_point": [list(self.principal_point)],
            "image_size": [list(self.image_size)],
            "in_ndc": True,
        }


def opengl_matrices(
    camera: Camera, near: float = 0.1, far: float = 100.0, y_down: bool = False
) -> GLCamera:
    """OpenGL projection and view matrices that reproduce ``camera``'s pixels.

    In OpenGL's convention, which nvdiffrast follows, normalised device
    coordinates run from −1 at the left and bottom to +1 at the right and top,
    and an image is stored bottom-up: row 0 of nvdiffrast's output is clip
    ``y = −1``. A point that otsil projects to pixel position ``(u, v)`` (y
    down) lands at NDC ``(2u/W − 1, 1 − 2v/H)``, which is row ``H − 1 − i``
    of nvdiffrast's image for otsil's row ``i``: flip the rendered image
    vertically (``img.flip(1)`` on nvdiffrast's ``(B, H, W, C)``) to compare.
    With ``y_down=True`` clip y is negated instead, so nvdiffrast's rows are
    otsil's rows as they are; that mirrors the image, and triangles wound
    counter-clockwise on screen appear clockwise to the rasterizer.

    Depth maps to NDC z in ``[−1, 1]`` between ``near`` and ``far`` (OpenGL's
    ``glFrustum`` / ``glOrtho`` form); outside that range points are clipped.

    Parameters
    ----------
    camera : Camera
    near, far : float
        Clipping depths, ``0 < near < far`` for a perspective camera
        (``near < far`` for an orthographic one), in world units along the
        viewing direction.
    y_down : bool
        Negate clip y (see above).

    Returns
    -------
    GLCamera

    Examples
    --------
    >>> cam = Camera.default(64)
    >>> c = cam.to_opengl().clip([[0.0, 0.0, 0.0]])
    >>> (c[0, :2] / c[0, 3]).round(12).tolist()  # the image centre
    [0.0, 0.0]
    """
    near, far = float(near), float(far)
    if not near < far or (not camera.orthographic and near <= 0):
        raise ValueError(
            f"need 0 < near < far (near < far for an orthographic camera), got near={near}, "
            f"far={far}"
        )
    w, h = camera.resolution
    f = camera.focal
    cx, cy = camera.principal
    view = np.eye(4)
    view[:3, :3] = _TO_GL_EYE @ camera.rotation
    view[:3, 3] = -view[:3, :3] @ camera.eye
    proj = np.zeros((4, 4))
    depth = far - near
    if camera.orthographic:
        # x_ndc = 2 (f X + cx) / W - 1 and y_ndc = 1 - 2 (f Y_down + cy) / H, with w = 1
        proj[0, 0], proj[0, 3] = 2 * f / w, 2 * cx / w - 1
        proj[1, 1], proj[1, 3] = 2 * f / h, 1 - 2 * cy / h
        proj[2, 2], proj[2, 3] = -2 / depth, -(far + near) / depth
        proj[3, 3] = 1.0
    else:
        # the same with w = -z_eye = depth, so the principal point terms go to column 2
        proj[0, 0], proj[0, 2] = 2 * f / w, 1 - 2 * cx / w
        proj[1, 1], proj[1, 2] = 2 * f / h, 2 * cy / h - 1
        proj[2, 2], proj[2, 3] = -(far + near) / depth, -2 * far * near / depth
        proj[3, 2] = -1.0
    if y_down:
        proj[1] = -proj[1]
    return GLCamera(proj, view, (w, h), bool(y_down))


def pytorch3d_camera(camera: Camera) -> PyTorch3DCamera:
    """``camera`` in PyTorch3D's conventions (see :class:`PyTorch3DCamera`).

    PyTorch3D's screen point ``(W/2 − s x, H/2 − s y)``, ``s = min(W, H)/2``,
    of NDC ``(x, y)`` is otsil's pixel position of the same world point, so
    ``fx = fy = f / s`` and ``p = ((W/2 − cx) / s, (H/2 − cy) / s)``; the
    view rotation is otsil's with its x and y axes negated, transposed for
    row vectors.

    Examples
    --------
    >>> c = Camera.default(64).to_pytorch3d()
    >>> c.principal_point, c.T.round(12).tolist() == [0, 0, 3.5]
    ((0.0, 0.0), True)
    """
    w, h = camera.resolution
    s = min(w, h) / 2.0
    cx, cy = camera.principal
    rot = _TO_P3D_VIEW @ camera.rotation  # world to PyTorch3D view, column vectors
    R = rot.T.copy()
    T = -rot @ camera.eye
    f = camera.focal / s
    return PyTorch3DCamera(
        R=R,
        T=T,
        focal_length=(f, f),
        principal_point=((w / 2.0 - cx) / s, (h / 2.0 - cy) / s),
        image_size=(h, w),
        orthographic=camera.orthographic,
    )
