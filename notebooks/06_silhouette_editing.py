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
# # 6. Silhouette editing and animation
#
# **What this notebook teaches.** The target of a morph need not come from a
# mesh: any binary mask will do. That turns the method into an editing tool
# (the paper's silhouette-driven animation, §4 and Fig. 3 of *Projective
# Shape Metamorphosis With Optimal Transport*): render the mesh, *edit its
# silhouette* in 2D, and let the mesh follow. The saved snapshots of the
# morph are the frames of an animation from the original pose to the edited
# one. You will
#
# 1. render the puppet and raise one arm in its silhouette with
#    `otsil.edit.rotate_region`, the function behind `otsil edit-mask`;
# 2. morph the puppet to the edited silhouette with the settings of
#    `otsil animate`, and measure what the morph did to the rest of the mesh;
# 3. look at the frames, and play them as an animation in Jupyter.
#
# The source distribution is the pixels of the rendered mesh, the target the
# pixels of the edit (paper Eq. 8–9): with $I$ the edited mask and
# $\mathcal{R}_{\text{sil}}(C, \theta)$ the mesh's silhouette under camera $C$,
#
# $$\mathcal{S}(\theta) = \mathfrak{D}\big(\mathcal{R}_{\text{sil}}(C, \theta)\big),
# \qquad \mathcal{T}(I) = \mathfrak{D}(I),$$
#
# and the velocity of a vertex $v$ averages the back-projected W1 gradients of
# the pixels whose visual cone holds one of its triangles (Eq. 10):
#
# $$\mathfrak{L}(p, v) = \frac{1}{|T|} \sum_{t \in T} \mathcal{V}(p; t)\,
# C^{-T}\, \nabla_p W^1 .$$
#
# W1 ($p = 1$) matters here: its optimal plan moves only the mass that has
# to move, so the pixels the edit did not touch stay where they are.

# %%
import sys

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation

import otsil
from otsil.animation import PIXEL_LR
from otsil.edit import rotate_region
from otsil.quality import count_self_intersections
from otsil.render import overlay_outline, shade

# %% [markdown]
# ## Render and edit
#
# The puppet stands in an A pose, its arms almost horizontal. We select the
# arm on the image's right by a box of pixels and turn it by 40° about a
# pivot at the shoulder. `rotate_region` turns the part inside `region` by
# the full angle within `radius` pixels of the pivot and lays it over the
# rest of the silhouette; `otsil edit-mask --rotate PX,PY,ANGLE,RADIUS --box
# X0,Y0,X1,Y1` does the same from the command line.

# %%
resolution = 128
camera = otsil.Camera.default(resolution)
puppet = otsil.normalize(otsil.data.load("puppet"))
mask = otsil.rasterize(puppet, camera).mask

rows, cols = np.mgrid[0:resolution, 0:resolution]
arm = (cols >= 0.62 * resolution) & (rows >= 0.3 * resolution) & (rows < 0.47 * resolution)
pivot = (0.62 * resolution, 0.38 * resolution)  # (x, y) of the shoulder, pixels
edited = rotate_region(mask, pivot, 40.0, radius=0.45 * resolution, region=arm)

print(f"arm: {(arm & mask).sum()} pixels, edited silhouette: {edited.sum()} pixels")
print(f"IoU of the edit with the original: {otsil.iou(mask, edited):.3f}")
fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
axes[0].imshow(mask, cmap="gray")
axes[0].imshow(np.ma.masked_equal(arm & mask, False), cmap="autumn", alpha=0.7)
axes[0].plot(*pivot, "c+", ms=12)
axes[0].set_title("selected arm, pivot +", fontsize=10)
axes[1].imshow(edited, cmap="gray")
axes[1].set_title("edited silhouette", fontsize=10)
axes[2].imshow(overlay_outline(shade(puppet, camera), edited))
axes[2].set_title("mesh and the edit's outline", fontsize=10)
for ax in axes:
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Let the mesh follow
#
# The edited mask is the target; its size (128²) sets the evaluation
# resolution, and `morph` uses `Camera.default` at that size, the camera we
# rendered with. We follow with the paper's W1 pixel strategy rendered at
# the edit's own resolution (`resolution=None`) and Large Steps with the step
# size `otsil animate` gives the pixel strategies, `PIXEL_LR` (0.01).
# (`otsil animate` itself defaults to the hybrid strategy, `otsil.animation`;
# exercise 3 compares it.) The library's default step (0.3, right
# for a metamorphosis between different shapes) overshoots on an edit this
# small: with it, this morph reaches IoU 0.92 within ten iterations, then
# overshoots and falls to 0.60 by iteration 30 (drop `integrator_options`
# below to see it). We keep a
# snapshot every 5 iterations: those are the animation's frames.

# %%
result = otsil.morph(
    puppet,
    edited,
    strategy=otsil.PixelsW1(resolution=None),  # the paper's W1 (otsil.Pixels is W2)
    integrator_options={"lr": PIXEL_LR},
    iterations=60,
    save=5,
    normalize=False,  # the puppet is normalised already, as it was rendered
)
print(f"IoU with the edit: {result.iou[0]:.3f} -> {result.iou[-1]:.3f} ({result.stopped})")

frames = sorted(result.snapshots)
images = [overlay_outline(shade(result.mesh_at(i), camera), edited) for i in frames]
fig, axes = plt.subplots(2, (len(frames) + 1) // 2, figsize=(12, 4.2))
for ax in axes.ravel():
    ax.axis("off")
for ax, i, image in zip(axes.ravel(), frames, images, strict=False):
    ax.imshow(image)
    ax.set_title(f"it {i}, IoU {result.iou[i]:.3f}", fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# What did the morph do to the parts the edit left alone, and to the surface?
# We measure how far the vertices that project outside the turned box moved
# (relative to the mesh's bounding-box diagonal), and count self-intersecting
# face pairs before and after.

# %%
start, final = result.mesh_at(0), result.mesh
uv, _ = camera.project(start.vertices)
j = np.clip(uv[:, 0].astype(int), 0, resolution - 1)
i = np.clip(uv[:, 1].astype(int), 0, resolution - 1)
outside = ~arm[i, j]
moved = np.linalg.norm(final.vertices - start.vertices, axis=1)
diagonal = np.linalg.norm(np.ptp(start.vertices, axis=0))
print(
    f"vertices outside the box: median move {np.median(moved[outside]) / diagonal:.2%}, "
    f"95th percentile {np.percentile(moved[outside], 95) / diagonal:.2%} of the diagonal"
)
print(f"inside the box: median move {np.median(moved[~outside]) / diagonal:.2%} of the diagonal")
print(
    f"self-intersecting face pairs: {count_self_intersections(start)} before, "
    f"{count_self_intersections(final)} after"
)

# %% [markdown]
# The arm swings up and the rest of the puppet stays nearly still, as W1
# promises. The arm does not turn like a rigid bone, though: transport moves
# each pixel's mass along a straight path to wherever the target lacks it,
# so the arm bends and stretches on the way, and the IoU stops short of 1
# (the frames show where the outline is not reached). Whether the surface
# stays free of self-intersections is printed above rather than promised:
# nothing in the method prevents them. The edit is also only 2D: nothing
# says where the arm should go in depth, and the mesh does whatever is
# cheapest. Exercise 2 explores a second view.
#
# ## Animation
#
# In Jupyter the next cell plays the frames. Run as a plain script it only
# builds the animation object (matplotlib's HTML export needs a notebook to
# show it in). `otsil animate puppet edited.png --out DIR` writes the same
# frames and a GIF from the command line.

# %%
fig, ax = plt.subplots(figsize=(3.5, 3.5))
ax.axis("off")
shown = ax.imshow(images[0])


def draw(k):
    shown.set_data(images[k])
    return (shown,)


animation = FuncAnimation(fig, draw, frames=len(images), interval=200, blit=True)
if "IPython" in sys.modules:
    from IPython.display import HTML, display

    display(HTML(animation.to_jshtml()))
plt.close(fig)

# %% [markdown]
# ## Exercises
#
# 1. Lower the arm instead (a negative angle), or move the head with
#    `otsil.edit.warp_points` (source and destination points; pairs of equal
#    points pin the rest). Which edits does the mesh follow well, and which
#    leave artefacts?
# 2. Give `morph` a side camera, `camera=otsil.Camera.default(128, view="right")`,
#    and a target rendered from that camera: does the result of the front
#    edit survive a second, separate morph from the side?
# 3. Replace `otsil.PixelsW1(resolution=None)` by `otsil.Centroids()` (W2).
#    W2 moves all the mass: how far do the vertices outside the box move now?
#    Then follow with `otsil.animation.follow(puppet, edited, camera)`, the
#    settings of `otsil animate` and the studio (the hybrid strategy: centroids
#    plus a boundary term, Large Steps at 0.1, no remeshing).
