# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 3. Sampling strategies and the lift
#
# **What this notebook teaches.** The target is a distribution of pixels; the
# *source* must be one too, and its points must be tied to the mesh so that
# their motion can be handed back to the vertices. The paper offers three
# ways (§3.2), all in otsil as *strategies* with a `.sample(mesh, camera)`
# method:
#
# | strategy | samples | p | lift to vertices |
# |---|---|---|---|
# | `otsil.Vertices()` | projected vertices | 2 | each to its vertex (Eq. 11–12) |
# | `otsil.Centroids()` | projected face centroids | 2 | to the face's corners (Eq. 13–14) |
# | `otsil.PixelsW1()` | source pixel centres | 1 | faces in the visual cone (Eq. 9–10) |
#
# All three give their samples uniform mass. A pixel's "visual cone" is every
# face whose projection contains its centre, front and back; those faces pass
# what they receive on to their corners. `PixelsW1` is the paper's pixel
# strategy (W1, each face the mean of its pixels) and the one this notebook
# studies. otsil's *default* pixel strategy, `otsil.Pixels()` (`"pixels"`), is
# not the paper's: it transports the same pixels with W2 (p = 2) and each face
# sums its pixels, because on Armadillo → Suzanne the W1 version plateaus at
# IoU ≈ 0.81 where this one reaches 0.98 (its docstring has the figures).
#
# A strategy returns `Samples(positions, masses, p, lift)`, where `lift` is a
# sparse matrix (or linear operator) 𝔏 of shape (3V, 2N) from stacked
# per-sample image vectors to stacked vertex vectors. You will look at the
# samples, at the vertex velocities they produce (projected back into the
# image), and at the two choices of lift: the chain rule Jᵀ and the
# pseudo-inverse J⁺.
#
# Equations are numbered as in the paper otsil implements, *Projective Shape
# Metamorphosis With Optimal Transport* ("the paper" below).
#
# The velocity of the mesh parameters is the lifted transport gradient
# (Eq. 7), $\partial\theta / \partial t = (\mathfrak{L} \circ \nabla)\,
# W^p(\mathcal{S}(\theta), \mathcal{T}(I))$, with, per strategy,
#
# $$\text{vertices: } \mathcal{S}(\theta) = \{C \cdot v_i\},\;
# \mathfrak{L}(p, v) = C^{-T} \nabla_p W^2 \quad \text{(Eq. 11–12)},$$
#
# $$\text{centroids: } \mathcal{S}(\theta) = \{C \cdot c_i\},\;
# \mathfrak{L}(p, v) = \frac{1}{|T|}\, C^{-T} \nabla_p W^2 \quad \text{(Eq. 13–14)},$$
#
# $$\text{pixels: } \mathcal{S}(\theta) = \mathfrak{D}(\mathcal{R}_{\text{sil}}(C, \theta)),\;
# \mathfrak{L}(p, v) = \frac{1}{|T|} \sum_{t \in T} \mathcal{V}(p; t)\,
# C^{-T} \nabla_p W^1 \quad \text{(Eq. 9–10)},$$
#
# where $T$ is the set of triangles around $v$ (for centroids, the
# sample's triangle) and $C^{-T}$ takes image vectors to world space.

# %%
import matplotlib.pyplot as plt
import numpy as np

import otsil
from otsil.render import outline

# %%
camera = otsil.Camera.default(128)
mesh = otsil.normalize(otsil.shapes.puppet(max_faces=3000))
target = otsil.rasterize(otsil.normalize(otsil.data.load("blob")), camera).mask
strategies = {
    "vertices": otsil.Vertices(),
    "centroids": otsil.Centroids(),
    "pixels": otsil.PixelsW1(resolution=None),  # the paper's W1; None: render at 128²
}
samples = {name: s.sample(mesh, camera) for name, s in strategies.items()}
for name, s in samples.items():
    print(f"{name:9s}: {s.n:5d} samples, p = {s.p}, lift {s.lift.shape} ({type(s.lift).__name__})")

# %% [markdown]
# ## The three source distributions
#
# The target's outline is drawn in red. Vertices and centroids are spread over
# the *surface*, front and back, so they pile up where the surface is seen at
# a grazing angle; pixels are spread uniformly over the silhouette, like the
# target.

# %%
edge = np.argwhere(outline(target))[:, ::-1] + 0.5


def frame(ax, title):
    ax.plot(*edge.T, ",", color="C3")
    ax.set_xlim(0, camera.width)
    ax.set_ylim(camera.height, 0)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])


fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
for ax, (name, s) in zip(axes, samples.items(), strict=True):
    ax.scatter(*s.positions.T, s=0.5, c="C0")
    frame(ax, f"{name}: {s.n} samples")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Velocities, lifted to the vertices
#
# `otsil.vertex_velocity(mesh, camera, target, strategy)` samples, transports
# to the target and lifts (Eq. 7). The result is a world-space velocity per
# vertex. To see it in the image we push it forward with the camera Jacobian
# J (shape (V, 2, 3)): the image motion of vertex k is J_k v_k. W2 velocities
# are displacements of several pixels, W1 ones at most one pixel, so each
# panel is scaled to a longest arrow of 12 pixels.

# %%
estimates = {name: otsil.vertex_velocity(mesh, camera, target, s) for name, s in strategies.items()}
uv, _ = camera.project(mesh.vertices)
jac = camera.jacobian(mesh.vertices)

fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
for ax, (name, est) in zip(axes, estimates.items(), strict=True):
    duv = np.einsum("kij,kj->ki", jac, est.velocity)
    duv *= 12 / np.linalg.norm(duv, axis=1).max()
    still = np.linalg.norm(est.velocity, axis=1) == 0
    step = slice(None, None, 3)
    ax.quiver(*uv[step].T, *duv[step].T, angles="xy", scale_units="xy", scale=1, width=0.003)
    frame(ax, f"{name}: {still.sum()} vertices get no velocity")
    print(
        f"{name:9s}: cost {est.cost:8.3f}, solver {est.transport.solver}, "
        f"seconds {dict((k, round(v, 3)) for k, v in est.seconds.items())}"
    )
plt.tight_layout()
plt.show()

# %% [markdown]
# All three pull the hands and feet in and push the body out to fill the
# blob. Vertices and centroids give displacements to barycentric targets
# (W2), long where the mismatch is large; pixels give mean unit directions
# (W1, notebook 2), of similar length wherever mass must move — here nearly
# everywhere, as the blob has almost twice the puppet's pixels. Pixel
# velocities also fan out evenly over the silhouette, since the samples are
# spread like the target's. With pixels, vertices none of whose faces covers a pixel
# centre get no velocity at all: a smoothing integrator (notebook 4) carries
# them along with their neighbours.

# %% [markdown]
# ## Two lifts: Jᵀ and J⁺
#
# A sample at world point q projects to u = π(q), with Jacobian J = ∂u/∂q
# (2×3). Two ways to turn an image vector δu into a world vector:
#
# - **Jᵀ δu** (`lift="transpose"`): the chain rule. Applied to −∂W/∂u it gives
#   the true negative gradient −∂W/∂q — but its size scales with (f/Z)², the
#   squared pixels-per-world-unit, so a step size tuned at one resolution is
#   wrong at another;
# - **J⁺ δu = Jᵀ(JJᵀ)⁻¹ δu** (`lift="pinv"`, the default): the smallest world
#   motion whose projection moves by δu,
#   $J^{+} \delta u = \arg\min_{\delta q} \{\|\delta q\| : J \delta q = \delta u\}
#   = J^\top (J J^\top)^{-1} \delta u$. Applied to a *velocity* in pixels
#   (notebook 2: −∇ᵢ/(p aᵢ)), it moves the projections by that many pixels.
#
# The cleanest test: lift the same one-pixel translation to the right for
# every sample, then look at how far the vertices' projections move.

# %%
for lift in ("pinv", "transpose"):
    for name, cls in [("vertices", otsil.Vertices), ("centroids", otsil.Centroids)]:
        s = cls(lift=lift).sample(mesh, camera)
        shift = np.tile([1.0, 0.0], s.n)  # every sample: one pixel to the right
        v = np.asarray(s.lift @ shift).reshape(-1, 3)
        duv = np.einsum("kij,kj->ki", jac, v)
        print(
            f"lift={lift:9s} {name:9s}: projected vertex motion x {duv[:, 0].mean():9.3f} "
            f"± {duv[:, 0].std():7.3f} px, y {duv[:, 1].mean():+.1e} px"
        )
depth = camera.to_camera(mesh.vertices)[:, 2]
scale = (camera.focal / depth) ** 2
print(f"(f/Z)^2 over the mesh: {scale.min():.0f} to {scale.max():.0f}")

# %% [markdown]
# With J⁺ a one-pixel translation of the samples is (for vertices exactly, for
# centroids up to the averaging over faces) a one-pixel translation of the
# mesh. With Jᵀ it is (f/Z)² ≈ 2500 pixels, varying with depth — and twice
# that for centroids, where each vertex sums 1/3 of the vector of each of its
# about six faces.
#
# Up to that scale, the two lifts point the same way. Let us compare the
# vertex velocities the two lifts give for the centroid strategy. The
# gradient lift gives each face's corners weight 1/3 and carries the factor
# 2aᵢ of the gradient; the velocity lift averages over the `valence` faces
# around each vertex and divides by 2aᵢ. Near the image centre J⁺ ≈ (Z/f)² Jᵀ,
# so we expect |Jᵀ lift| / |J⁺ lift| ≈ (f/Z)² · 2aᵢ · valence / 3.

# %%
pinv = otsil.vertex_velocity(mesh, camera, target, otsil.Centroids(lift="pinv")).velocity
grad = otsil.vertex_velocity(mesh, camera, target, otsil.Centroids(lift="transpose")).velocity
cos = np.sum(pinv * grad, axis=1) / (np.linalg.norm(pinv, axis=1) * np.linalg.norm(grad, axis=1))
print(f"per-vertex cosine between the two lifts: min {cos.min():.4f}, median {np.median(cos):.6f}")

valence = np.bincount(mesh.faces.ravel(), minlength=mesh.n_vertices)
predicted = (camera.focal / depth) ** 2 * (2 / mesh.n_faces) * valence / 3
ratio = np.linalg.norm(grad, axis=1) / np.linalg.norm(pinv, axis=1)
fig, ax = plt.subplots(figsize=(4.5, 4))
ax.scatter(predicted, ratio, s=1)
ax.axline((predicted.mean(), predicted.mean()), slope=1, color="C3", lw=0.8, label="y = x")
ax.set_xlabel("(f/Z)² · 2a · valence / 3")
ax.set_ylabel("|Jᵀ lift| / |J⁺ lift| per vertex")
ax.legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# The directions agree almost exactly: the averaging weights are one scalar
# per vertex, and JJᵀ is nearly a multiple of the identity this close to the
# optical axis. The sizes differ by a large factor that depends on depth,
# resolution and mesh size — which is why otsil's default is J⁺, with
# integrator step sizes that keep their meaning in world units.

# ## Exercises
#
# 1. Run the translation test with `otsil.PixelsW1(resolution=None, lift=...)`.
#    Its `lift` is a `LinearOperator`: why can it not be a plain sparse matrix
#    cheaply (hint: face averages, then vertex averages)? Then run it with
#    otsil's default `otsil.Pixels(resolution=None)`, whose faces *sum* their
#    pixels: why is a one-pixel translation no longer a one-pixel motion?
# 2. Use `otsil.Centroids(weights="area")`. Where do the sample masses change
#    most, and how does the velocity field change?
# 3. Render the source at 64² instead (`camera.with_resolution(64)`) and
#    repeat the lift comparison. By what factor does the Jᵀ velocity change,
#    and the J⁺ one?
