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
# # 5. A full metamorphosis, and the baseline that cannot start
#
# **What this notebook teaches.** `otsil.morph` is the whole method in one
# loop (paper §3): sample the source, transport to the target silhouette, lift,
# integrate, measure IoU, repeat. You will
#
# 1. morph the puppet into the blob at a small resolution, read its history
#    (IoU and seconds per stage) and look at its filmstrip;
# 2. compare optimal transport with the differentiable-rasterization baseline
#    (`strategy="diffrast"`, an nvdiffrast-style silhouette gradient, paper
#    §4.1) on a case where the two silhouettes do not overlap. The image-loss
#    gradient lives on the rendered boundary and knows nothing about a target
#    that is farther than a pixel away; transport sees the whole target.
#
# Equations are numbered as in the paper otsil implements, *Projective Shape
# Metamorphosis With Optimal Transport* ("the paper" below).
#
# Each iteration $k$ estimates the velocity (Eq. 7) and integrates it, and
# the run is measured by the intersection over union of the rendered and the
# target masks:
#
# $$v^{(k)} = (\mathfrak{L} \circ \nabla)\, W^p\big(\mathcal{S}(\theta^{(k)}),
# \mathcal{T}(I)\big), \qquad \theta^{(k+1)} = \mathrm{step}\big(\theta^{(k)},
# v^{(k)}\big), \qquad \mathrm{IoU} = \frac{|A \cap B|}{|A \cup B|}.$$

# %%
import tempfile
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

import otsil
import otsil.report

# %% [markdown]
# ## Puppet → blob
#
# Small settings, so this runs in seconds: 128² evaluation resolution, the
# pixel strategy rendering the source at that same resolution
# (`Pixels(resolution=None)`; its default renders at 256² whatever the
# camera), the default Large Steps integrator, 30 iterations, a snapshot every
# 5 iterations. `morph` normalises both meshes into a common frame.
#
# `otsil.Pixels` is otsil's pixel strategy, not quite the paper's: it
# transports the pixels with W2 and each face sums its pixels' velocities.
# The paper's version (W1, face means; notebook 3) is `otsil.PixelsW1`, which
# on larger metamorphoses stalls near IoU 0.8 (exercise 2).

# %%
result = otsil.morph(
    "puppet",
    "blob",
    strategy=otsil.Pixels(resolution=None),
    resolution=128,
    iterations=30,
    save=5,
)
print(f"stopped: {result.stopped}; IoU {result.iou[0]:.3f} -> {result.iou[-1]:.3f}")
print(
    " it    IoU    cost  samples  targets  seconds (sample, transport, lift, integrate, evaluate)"
)
for record in result.history[::5]:
    secs = ", ".join(
        f"{record.seconds.get(k, 0):.3f}"
        for k in ("sample", "transport", "lift", "integrate", "evaluate")
    )
    print(
        f"{record.iteration:3d}  {record.iou:.3f}  {record.cost:6.3f}  "
        f"{record.n_samples:7d}  {record.n_targets:7d}  ({secs})"
    )

# %% [markdown]
# `otsil.report` writes the pictures the command line tool writes. It saves
# PNG files (into a temporary folder here) and switches matplotlib to its
# file-only "Agg" backend, so we note the notebook's backend and switch back
# afterwards.

# %%
backend = matplotlib.get_backend()
with tempfile.TemporaryDirectory() as tmp:
    strip = otsil.report.filmstrip(
        result, Path(tmp) / "filmstrip.png", label="puppet -> blob, pixels"
    )
    curve = otsil.report.plot_iou({"pixels": result}, Path(tmp) / "iou.png")
    strip_image, curve_image = plt.imread(strip), plt.imread(curve)
matplotlib.use(backend)

fig, axes = plt.subplots(2, 1, figsize=(12, 7), gridspec_kw={"height_ratios": [1, 1.3]})
axes[0].imshow(strip_image)
axes[1].imshow(curve_image)
for ax in axes:
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# The limbs retract, the torso swells into the blob's bean shape, and IoU
# climbs fastest in the first iterations, while the mass outside the target
# is large. Each iteration's time goes mostly to the transport stage and to
# rendering the source (`sample`).

# %% [markdown]
# ## When the silhouettes do not overlap
#
# A small ball on the left must move to a ball of the same size on the right.
# At the start IoU is 0: the rendered silhouette does not touch the target.

# %%
camera = otsil.Camera.default(128)
ball = otsil.normalize(otsil.data.load("sphere"))
source = ball.with_vertices(0.35 * ball.vertices + [-0.55, 0.1, 0.0])
target = otsil.rasterize(ball.with_vertices(0.35 * ball.vertices + [0.5, -0.1, 0.0]), camera).mask
print("IoU at the start:", otsil.iou(otsil.rasterize(source, camera).mask, target))

transport_velocity = otsil.vertex_velocity(source, camera, target, otsil.Centroids()).velocity
loss, gradient = otsil.silhouette_loss_and_gradient(source, camera, target)
baseline_velocity = -gradient
touched = np.count_nonzero(np.linalg.norm(gradient, axis=1))
print(f"image loss {loss:.1f}; {touched} of {source.n_vertices} vertices get a baseline gradient")

# %% [markdown]
# Both velocities pushed into the image with the camera Jacobian (each field
# scaled to a longest arrow of 15 pixels, since only directions compare):

# %%
uv, _ = camera.project(source.vertices)
jac = camera.jacobian(source.vertices)
fig, axes = plt.subplots(1, 2, figsize=(10, 5))
fields = [
    ("optimal transport (centroids)", transport_velocity),
    ("diffrast baseline: −∂loss/∂x", baseline_velocity),
]
for ax, (title, v) in zip(axes, fields, strict=True):
    duv = np.einsum("kij,kj->ki", jac, v)
    duv *= 15 / np.linalg.norm(duv, axis=1).max()
    ax.imshow(target, cmap="Oranges", alpha=0.4, extent=(0, 128, 128, 0))
    ax.imshow(
        np.ma.masked_equal(otsil.rasterize(source, camera).mask, False),
        cmap="Blues",
        alpha=0.4,
        extent=(0, 128, 128, 0),
        vmin=0,
        vmax=1.5,
    )
    ax.quiver(*uv.T, *duv.T, angles="xy", scale_units="xy", scale=1, width=0.003)
    ax.set_title(title, fontsize=10)
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# Transport pulls the whole ball towards the target. The image-loss gradient
# lives only on the rendered boundary and points *inwards*: with no overlap,
# the cheapest way to lower the L2 image loss is to shrink the source.
#
# Now both in the loop, with the *same* integrator and settings. Large Steps'
# uniform normalisation makes the step size independent of the velocity's
# overall scale, so the comparison does not favour either field; a smaller
# momentum (β₁ = 0.5) keeps the transport run from overshooting.

# %%
runs = {
    name: otsil.morph(
        source,
        target,
        camera=camera,
        strategy=name,
        iterations=50,
        normalize=False,
        save=10,
        integrator_options={"lr": 0.05, "betas": (0.5, 0.999)},
    )
    for name in ("centroids", "diffrast")
}
for name, run in runs.items():
    print(f"{name:9s}: IoU {run.iou[0]:.3f} -> {run.iou[-1]:.3f} (best {run.iou.max():.3f})")

with tempfile.TemporaryDirectory() as tmp:
    curve_image = plt.imread(
        otsil.report.plot_iou(runs, Path(tmp) / "iou.png", title="no overlap at the start")
    )
    strips = [
        plt.imread(otsil.report.filmstrip(run, Path(tmp) / f"{name}.png", label=name))
        for name, run in runs.items()
    ]
matplotlib.use(backend)

fig, axes = plt.subplots(3, 1, figsize=(11, 9), gridspec_kw={"height_ratios": [1.4, 1, 1]})
for ax, image in zip(axes, [curve_image, *strips], strict=True):
    ax.imshow(image)
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# The baseline never gets a signal from the target: its IoU stays at zero and
# the ball only shrinks. The transport run crosses the gap and settles on the
# target.

# %% [markdown]
# ## Exercises
#
# 1. Move the target ball so that it overlaps the source by a few pixels. How
#    many iterations does the diffrast baseline need now, compared with
#    transport?
# 2. Rerun the puppet with `strategy="centroids"`, with `"vertices"` and with
#    the paper's pixel strategy, `otsil.PixelsW1(resolution=None)` (same
#    iterations). Which reaches the highest IoU, and which is fastest per
#    iteration? Look at `record.seconds`.
# 3. Pass `target_iou=0.9` to `morph`. Which field of the result tells you why
#    it stopped, and how many iterations did it save?
