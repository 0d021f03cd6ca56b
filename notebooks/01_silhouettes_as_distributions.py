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
# # 1. Silhouettes as distributions
#
# **What this notebook teaches.** The method never compares images pixel by
# pixel. It turns a binary silhouette into a *discrete probability
# distribution*: one point at the centre of every foreground pixel, each with
# the same mass (paper Eq. 8, Fig. 1). Once silhouettes are point clouds with
# masses, optimal transport can compare them even when they do not overlap.
#
# You will
#
# 1. render a mesh with `otsil.rasterize` and look at what the rasterizer
#    returns (mask, front face, depth, and *all* fragments — front and back);
# 2. turn the mask into points and masses with `otsil.mask_to_points`;
# 3. coarsen the distribution with `otsil.coarsen_mask`, which keeps the total
#    mass and the centre of mass, and see why that is the right way to make a
#    big target small.
#
# Equations are numbered as in the paper otsil implements, *Projective Shape
# Metamorphosis With Optimal Transport* ("the paper" below).
#
# Pixel convention, used everywhere in otsil: pixel (row *i*, column *j*) has
# its centre at (*j* + ½, *i* + ½) in pixel units, x to the right, y down.

# %%
import matplotlib.pyplot as plt
import numpy as np

import otsil
from otsil.render import shade

# %% [markdown]
# ## Render a mesh
#
# `otsil.data.load` gives the built-in shapes without any download. We centre
# and scale the puppet to the unit sphere with `otsil.normalize`, so that the
# default camera (on the +z axis, looking at the origin) frames it.

# %%
mesh = otsil.normalize(otsil.data.load("puppet"))
camera = otsil.Camera.default(128)
raster = otsil.rasterize(mesh, camera, fragments=True)
print(mesh.n_vertices, "vertices,", mesh.n_faces, "faces;", camera)
print("mask", raster.mask.shape, raster.mask.dtype, "foreground pixels:", raster.mask.sum())

# %% [markdown]
# `raster.mask` is the silhouette, `raster.face_id` the front-most face at each
# pixel (−1 on the background) and `raster.depth` its camera depth.
# `raster.fragments` lists *every* (pixel, face) pair whose triangle covers the
# pixel centre, hidden ones included: a closed surface covers each pixel centre
# an even number of times (in and out). The pixel strategy (notebook 3) uses
# these fragments — the pixel's "visual cone" — to pass motion to front and
# back faces alike. From the front the puppet's limbs do not overlap its body,
# so every pixel sees exactly two layers; from the side (`view="right"`) arms
# and legs line up behind each other and the count goes up.

# %%
side = otsil.rasterize(mesh, otsil.Camera.default(128, view="right"), fragments=True)
for name, r in [("front", raster), ("side", side)]:
    count = np.bincount(r.fragments.pixel, minlength=r.mask.size).reshape(r.mask.shape)
    print(f"{name}: fragments per foreground pixel", np.unique(count[r.mask]))
layers = np.bincount(side.fragments.pixel, minlength=side.mask.size).reshape(side.mask.shape)

fig, axes = plt.subplots(1, 4, figsize=(13, 3.4))
axes[0].imshow(shade(mesh, camera))
axes[0].set_title("shaded (otsil.render.shade)")
axes[1].imshow(raster.mask, cmap="gray")
axes[1].set_title("mask")
depth = np.where(raster.mask, raster.depth, np.nan)
im = axes[2].imshow(depth, cmap="viridis")
axes[2].set_title("depth of the front face")
fig.colorbar(im, ax=axes[2], fraction=0.046)
im = axes[3].imshow(np.where(side.mask, layers, np.nan), cmap="magma")
axes[3].set_title("side view: faces per pixel")
fig.colorbar(im, ax=axes[3], fraction=0.046)
for ax in axes:
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## From a mask to a distribution (Eq. 8)
#
# The silhouette renderer (Eq. 2) is the indicator of the rays that hit the
# surface, $\mathcal{R}_{\text{sil}}(C, \theta; x) = \mathcal{V}(x; C, \theta)
# \in \{0, 1\}$. A mask $I$ with $N$ foreground pixels $(i_k, j_k)$ becomes
# the empirical distribution of their centres (Eq. 8),
#
# $$\mathfrak{D}(I) = \sum_{k=1}^{N} \frac{1}{N}\, \delta_{x_k}, \qquad
# x_k = \big(j_k + \tfrac12,\; i_k + \tfrac12\big).$$
#
# `mask_to_points` returns the pixel centres of the foreground, shape (N, 2)
# in (x, y) pixel units, and uniform masses 1/N. At a tiny resolution the
# points are easy to see; we draw them over the mask, in the same pixel
# coordinates (`imshow`'s `extent` puts pixel edges at integers).

# %%
small_camera = otsil.Camera.default(32)
small_mask = otsil.rasterize(mesh, small_camera).mask
points, masses = otsil.mask_to_points(small_mask)
print(len(points), "points; masses sum to", masses.sum(), "; first point", points[0])

h, w = small_mask.shape
fig, ax = plt.subplots(figsize=(4, 4))
ax.imshow(small_mask, cmap="Greys", alpha=0.3, extent=(0, w, h, 0))
ax.scatter(points[:, 0], points[:, 1], s=6, c="C0")
ax.set_title("T(I): one point per pixel, mass 1/N")
ax.set_aspect("equal")
plt.show()

# %% [markdown]
# ## Coarsening
#
# A 1024² target holds 10⁵ points or more: too many for an exact solver.
# `coarsen_mask(mask, cell)` pools the mask into cells of `cell × cell` pixels.
# Each non-empty cell becomes one point at the *centroid of its pixels*, with
# their total mass. So the total mass stays 1 and the centre of mass does not
# move — a coarsened target pulls the source the same way on average.
# (`otsil.coarsen_points` does the same for any weighted point cloud.)

# %%
fine_points, fine_masses = otsil.mask_to_points(raster.mask)
fig, axes = plt.subplots(1, 4, figsize=(13, 3.4))
for ax, cell in zip(axes, [1, 4, 8, 16], strict=True):
    pts, mss = otsil.coarsen_mask(raster.mask, cell)
    centre = mss @ pts
    ax.scatter(pts[:, 0], pts[:, 1], s=2000 * mss, c="C0", alpha=0.7)
    ax.plot(*centre, "r+", ms=12)
    ax.set_xlim(0, 128)
    ax.set_ylim(128, 0)
    ax.set_aspect("equal")
    ax.set_title(f"cell {cell}: {len(pts)} points")
    print(
        f"cell {cell:2d}: {len(pts):5d} points, mass {mss.sum():.12f}, "
        f"centre {centre.round(6)} (fine: {(fine_masses @ fine_points).round(6)})"
    )
plt.suptitle("coarsen_mask: marker area ∝ mass, red + = centre of mass")
plt.tight_layout()
plt.show()

# %% [markdown]
# Cells on the boundary are only partly full, so they get less mass and their
# point sits off the cell centre, towards the shape: the coarse distribution
# still "knows" where the boundary is to within a fraction of a cell.

# %% [markdown]
# ## Exercises
#
# 1. Render the torus (`otsil.data.load("torus")`) from the side
#    (`view="right"`). Where do pixels see four layers, and where two? Why is
#    the count always even for a closed mesh?
# 2. Compare `coarsen_mask(mask, 4)` with `mask_to_points` of the mask
#    downsampled by taking every 4th pixel (`mask[2::4, 2::4]`, positions
#    scaled back by 4). Which one keeps the centre of mass, and by how much
#    does the other miss it?
# 3. Render the puppet with `Camera.default(128, view=...)` from another view
#    (see `Camera.default`'s docstring for the names). The distribution
#    changes completely though the mesh is the same: what does that imply for
#    matching a single silhouette?
