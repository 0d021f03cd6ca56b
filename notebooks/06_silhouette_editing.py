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
# mesh: any binary mask will do. That turns the method into an editing tool —
# render the mesh, *edit its silhouette* in 2D, and let the mesh follow. The
# saved snapshots of the morph are the frames of an animation from the
# original pose to the edited one. You will
#
# 1. render the puppet and raise one arm in its silhouette by a rotation
#    about the shoulder;
# 2. morph the puppet to the edited silhouette with the pixel strategy, whose
#    W1 transport moves only the mass that has to move;
# 3. look at the frames, and play them as an animation in Jupyter.

# %%
import sys

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation
from skimage.transform import rotate

import otsil
from otsil.render import overlay_outline, shade

# %% [markdown]
# ## Render and edit
#
# The puppet stands in an A pose, its arms almost horizontal. We select the
# arm on the image's right by a box of pixels and rotate it by 40° about a
# pivot at the shoulder.
#
# > **Placeholder.** These few lines stand in for the mask editor that otsil
# > does not have yet (a planned `otsil edit-mask`); replace them by the
# > library's tool when it exists. They use nothing but numpy and
# > `skimage.transform.rotate`.

# %%
resolution = 128
camera = otsil.Camera.default(resolution)
puppet = otsil.normalize(otsil.data.load("puppet"))
mask = otsil.rasterize(puppet, camera).mask

# --- placeholder mask edit (to be replaced by otsil's editing tool) ---
rows, cols = np.mgrid[0:resolution, 0:resolution]
arm = mask & (cols >= 0.62 * resolution) & (rows >= 0.3 * resolution) & (rows < 0.47 * resolution)
pivot = (0.62 * resolution, 0.38 * resolution)  # (column, row) of the shoulder
raised = rotate(arm.astype(float), 40, center=pivot, order=1) > 0.5  # degrees, counter-clockwise
edited = (mask & ~arm) | raised
# --- end of placeholder ---

print(f"arm: {arm.sum()} pixels, edited silhouette: {edited.sum()} pixels")
print(f"IoU of the edit with the original: {otsil.iou(mask, edited):.3f}")
fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
axes[0].imshow(mask, cmap="gray")
axes[0].imshow(np.ma.masked_equal(arm, False), cmap="autumn", alpha=0.7)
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
# The edited mask is the target. Its size (128²) sets the evaluation
# resolution, and `morph` uses `Camera.default` at that size — the camera we
# rendered with — after normalising the puppet the same way as above. We keep
# a snapshot every 3 iterations: those are the animation's frames.

# %%
result = otsil.morph(
    puppet,
    edited,
    strategy=otsil.PixelsW1(resolution=None),  # the paper's W1 (otsil.Pixels is W2)
    iterations=30,
    save=3,
)
print(f"IoU with the edit: {result.iou[0]:.3f} -> {result.iou[-1]:.3f} ({result.stopped})")

frames = sorted(result.snapshots)
images = [overlay_outline(shade(result.mesh_at(i), camera), edited) for i in frames]
fig, axes = plt.subplots(2, (len(frames) + 1) // 2, figsize=(12, 4.6))
for ax in axes.ravel():
    ax.axis("off")
for ax, i, image in zip(axes.ravel(), frames, images, strict=False):
    ax.imshow(image)
    ax.set_title(f"it {i}, IoU {result.iou[i]:.3f}", fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# The arm swings up, but not like a rigid bone: transport moves each pixel's
# mass along a straight path to wherever the target lacks it, so the arm
# bends and stretches on the way while the regularised integrator keeps the
# surface whole.
# The edit is also only 2D: nothing says where the arm should go in depth,
# and the mesh does whatever is cheapest. Exercise 2 explores a second view.
#
# ## Animation
#
# In Jupyter the next cell plays the frames. Run as a plain script it only
# builds the animation object (matplotlib's HTML export needs a notebook to
# show it in).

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
# 1. Lower the arm instead (a negative angle), or move the head by
#    translating its pixels (`np.roll` on a region). Which edits does the mesh
#    follow well, and which leave artefacts?
# 2. Give `morph` a side camera, `camera=otsil.Camera.default(128, view="right")`,
#    and a target rendered from that camera: does the result of the front
#    edit survive a second, separate morph from the side?
# 3. Replace `otsil.PixelsW1(resolution=None)` by `otsil.Centroids()`. W2 moves
#    all the mass: what happens to the parts of the puppet that the edit did
#    not touch?
