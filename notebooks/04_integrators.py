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
# # 4. Integrators: Large Steps, Adam, gradient descent
#
# **What this notebook teaches.** A strategy (notebook 3) gives one velocity
# per vertex. An *integrator* turns velocities into new positions (paper
# §3.3). The velocity field is noisy at the scale of single vertices — each
# vertex only sees a few samples — so *how* it is integrated decides whether
# the surface stays smooth. You will compare, on the same velocities,
#
# - `otsil.GradientDescent`: x ← x + lr · v;
# - `otsil.Adam`: the textbook per-coordinate Adam on g = −v;
# - `otsil.LargeSteps`: Nicolet et al. 2021 — optimise u = (I + λL) x, whose
#   gradient M⁻¹ g is a *smoothed* g, with a "uniform" Adam step.
#
# The paper (§3.3) integrates with the last one. In formulas, with the
# velocity $v = -g$ and the mesh Laplacian $L$,
#
# $$\text{GD: } x \leftarrow x + \eta\, v, \qquad
# \text{Large Steps: } u = M x,\; M = I + \lambda L,\;
# x \leftarrow M^{-1}\big(u - \eta\, \mathrm{Adam}(M^{-1} g)\big).$$
#
# Smoothness is measured by the Dirichlet energy of the displacement
# $d = x - x_0$,
#
# $$E(d) = \tfrac12 \sum_{(i,j) \in \text{edges}} \|d_i - d_j\|^2$$
#
# (`otsil.dirichlet_energy(x − x₀, faces)`): zero for a rigid translation,
# large for spikes.
#
# Equations are numbered as in the paper otsil implements, *Projective Shape
# Metamorphosis With Optimal Transport* ("the paper" below).
#
# Every integrator has the same interface: build it from the start positions
# and faces, call `step(velocity)`, get the new positions.

# %%
import matplotlib.pyplot as plt
import numpy as np

import otsil
from otsil.render import overlay_outline, shade

# %%
camera = otsil.Camera.default(128)
mesh = otsil.normalize(otsil.shapes.puppet(max_faces=3000))
target = otsil.rasterize(otsil.normalize(otsil.data.load("blob")), camera).mask
velocity = otsil.vertex_velocity(mesh, camera, target, otsil.Centroids()).velocity
print(f"{mesh.n_vertices} vertices; largest velocity {np.linalg.norm(velocity, axis=1).max():.3f}")

# %% [markdown]
# ## One step each, the same size
#
# Step sizes mean different things: GD's `lr` multiplies the velocity, Adam's
# is (on its first step) the move of *every* coordinate, Large Steps' is the
# largest move in u. To compare the *shape* of the steps, we scale each `lr`
# so that the first step moves the farthest vertex by 0.04 (the mesh has unit
# radius; at 128² that is about two pixels). The first step of each is linear
# in `lr`, so one trial step is enough.

# %%
kinds = {"gd": otsil.GradientDescent, "adam": otsil.Adam, "largesteps": otsil.LargeSteps}
x0 = mesh.vertices
lr = {}
for name, cls in kinds.items():
    trial = cls(x0, mesh.faces, lr=0.01).step(velocity)
    lr[name] = 0.01 * 0.04 / np.linalg.norm(trial - x0, axis=1).max()
print({k: round(float(v), 4) for k, v in lr.items()})

steps = 5
moved = {}
for name, cls in kinds.items():
    integrator = cls(x0, mesh.faces, lr=lr[name])
    for _ in range(steps):
        x = integrator.step(velocity)  # the same velocity every step
    moved[name] = x
    d = x - x0
    print(
        f"{name:10s}: mean move {np.linalg.norm(d, axis=1).mean():.4f}, "
        f"Dirichlet energy of the displacement {otsil.dirichlet_energy(d, mesh.faces):.5f}"
    )

# %% [markdown]
# Gradient descent moves each vertex along its own velocity: the noise of the
# field goes straight into the surface. Adam is worse: on its first step it
# moves every coordinate by ±lr whatever the velocity's size (m̂/√v̂ is the
# sign of g), so the small, noisy velocities are amplified as much as the
# large ones. Large Steps solves with M = I + λL twice per step: the update is
# smooth, its energy an order of magnitude below gradient descent's (and
# hundreds of times below Adam's) for a larger mean move.

# %%
view = camera.with_resolution(256)
fig, axes = plt.subplots(1, 4, figsize=(13, 4))
axes[0].imshow(
    overlay_outline(
        shade(mesh, view), otsil.rasterize(otsil.normalize(otsil.data.load("blob")), view).mask
    )
)
axes[0].set_title("start (target outline in red)", fontsize=9)
for ax, (name, x) in zip(axes[1:], moved.items(), strict=True):
    ax.imshow(shade(mesh.with_vertices(x), view))
    ax.set_title(f"{name}: {steps} steps, same velocity", fontsize=9)
for ax in axes:
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## In the loop
#
# In a real run the velocity is re-estimated after every step. `otsil.morph`
# runs the loop (notebook 5 looks at it closely); here we only swap the
# integrator, with the step sizes found above, for 20 iterations each.

# %%
runs = {
    name: otsil.morph(
        mesh,
        target,
        strategy="centroids",
        integrator=name,
        iterations=20,
        integrator_options={"lr": lr[name]},
        normalize=False,
        save=None,
    )
    for name in kinds
}
area0 = otsil.dirichlet_energy(x0, mesh.faces, "cotangent")
fig, axes = plt.subplots(1, 4, figsize=(14, 4), gridspec_kw={"width_ratios": [1.4, 1, 1, 1]})
for name, run in runs.items():
    axes[0].plot(run.iou, label=name)
    d = run.mesh.vertices - x0
    area = otsil.dirichlet_energy(run.mesh.vertices, mesh.faces, "cotangent")
    print(
        f"{name:10s}: IoU {run.iou[0]:.3f} -> {run.iou[-1]:.3f}; displacement energy "
        f"{otsil.dirichlet_energy(d, mesh.faces):7.3f}; surface area {area:.2f} (start {area0:.2f})"
    )
axes[0].set_xlabel("iteration")
axes[0].set_ylabel("IoU")
axes[0].legend()
for ax, (name, run) in zip(axes[1:], runs.items(), strict=True):
    ax.imshow(shade(run.mesh, view))
    ax.set_title(f"{name}: IoU {run.iou[-1]:.3f}", fontsize=9)
    ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# IoU alone would crown Adam: its per-coordinate normalisation makes every
# vertex move at full speed. The renders and the surface area (the cotangent
# Dirichlet energy of the positions) tell the rest: the surface is crumpled.
# Large Steps keeps the puppet a smooth surface while it moves; the price is
# speed at this step size — λ and `lr` trade one for the other (exercise 1).

# %% [markdown]
# ## Exercises
#
# 1. Rerun the loop with `otsil.LargeSteps` at `lr` 2, 4 and 8 times larger,
#    and with `lambda_=99` (`integrator_options={"lr": ..., "lambda_": 99}`).
#    Which combination reaches IoU 0.8 fastest while keeping the surface area
#    within 20 % of the start?
# 2. Use `otsil.large_steps_matrix(x0, mesh.faces, lambda_=19)` and
#    `scipy.sparse.linalg.spsolve` to smooth the velocity yourself: how does
#    M⁻¹v compare with the first Large Steps displacement (up to scale)?
# 3. Adam's first step is ±lr per coordinate. Check it: how many distinct
#    values does `np.abs(Adam(x0, mesh.faces, lr=0.01).step(velocity) - x0)`
#    take?
