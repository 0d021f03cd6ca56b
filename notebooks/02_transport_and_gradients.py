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
# # 2. Transport and its gradients
#
# **What this notebook teaches.** With both silhouettes as distributions
# (notebook 1), `otsil.transport` solves the optimal transport problem between
# them and returns the cost W_p^p, the *gradient* of that cost with respect to
# every source point, and each point's *barycentric target*. The gradient is
# what moves the source (paper §2.4, §3.1). You will see
#
# - the gradient as arrows on the image, for W2 (p = 2) and W1 (p = 1), and why
#   W1 leaves the overlap where it is;
# - exact transport (POT's network simplex) against entropic transport
#   (Sinkhorn with a *blur*), and what the blur does to the targets;
# - that on pixel grids the optimal plan is **not unique**: two exact solves
#   of the same problem can return different gradients with the same cost.
#
# Equations are numbered as in the paper otsil implements, *Projective Shape
# Metamorphosis With Optimal Transport* ("the paper" below).
#
# For source points $x_i$ with masses $a_i$ and target points $y_j$ with masses
# $b_j$, the discrete Kantorovich problem (Eq. 3–4, 6) is
#
# $$W_p^p = \min_{P \ge 0} \sum_{i,j} P_{ij}\, \|x_i - y_j\|^p
# \quad \text{s.t.} \quad \sum_j P_{ij} = a_i, \quad \sum_i P_{ij} = b_j .$$
#
# With the optimal plan $P$ held fixed (envelope theorem), the returned
# gradient is
#
# $$p = 2:\quad \nabla_i = 2\Big(a_i x_i - \sum_j P_{ij} y_j\Big), \qquad
# -\frac{\nabla_i}{2 a_i} = \hat y_i - x_i, \quad
# \hat y_i = \frac{1}{a_i} \sum_j P_{ij}\, y_j ,$$
#
# the step to the barycentric target $\hat y_i$, and
#
# $$p = 1:\quad \nabla_i = \sum_j P_{ij}\, \frac{x_i - y_j}{\|x_i - y_j\|},$$
#
# a mass-weighted mean of unit vectors.

# %%
import matplotlib.pyplot as plt
import numpy as np

import otsil
from otsil.strategies import image_velocity

# %% [markdown]
# ## Two small silhouettes
#
# At 48² the puppet and the blob give a few hundred points each: small enough
# for the exact solver to take milliseconds and for arrows to be readable.
# The blob covers the puppet's torso; hands and feet stick out of it.

# %%
camera = otsil.Camera.default(48)
source_mask = otsil.rasterize(otsil.normalize(otsil.data.load("puppet")), camera).mask
target_mask = otsil.rasterize(otsil.normalize(otsil.data.load("blob")), camera).mask
x, a = otsil.mask_to_points(source_mask)
y, b = otsil.mask_to_points(target_mask)
print(
    f"source {len(x)} points, target {len(y)} points, IoU {otsil.iou(source_mask, target_mask):.3f}"
)


def show_pair(ax, title):
    """Source (blue) and target (orange) pixel centres."""
    ax.scatter(*y.T, s=10, c="C1", alpha=0.35, label="target")
    ax.scatter(*x.T, s=4, c="C0", label="source")
    ax.set_xlim(0, camera.width)
    ax.set_ylim(camera.height, 0)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)


# %% [markdown]
# ## W2 and W1, exact
#
# For the arrows we draw the per-point *velocity* −∇ᵢ / (p aᵢ), in pixels
# (`otsil.strategies.image_velocity` is the function the strategies use for
# it). For p = 2 that is exactly `barycenter − x`.

# %%
w2 = otsil.transport(x, a, y, b, p=2, solver="exact")
w1 = otsil.transport(x, a, y, b, p=1, solver="exact")
v2 = image_velocity(w2.gradient, a, 2, "pinv")
v1 = image_velocity(w1.gradient, a, 1, "pinv")
print(
    f"W2^2 = {w2.cost:.3f} px^2, W1 = {w1.cost:.3f} px "
    f"({w2.seconds * 1e3:.0f} ms, {w1.seconds * 1e3:.0f} ms)"
)
print("p = 2: velocity == barycenter - x:", np.allclose(v2, w2.barycenter - x))
inside = target_mask[(x[:, 1]).astype(int), (x[:, 0]).astype(int)]
speed = np.linalg.norm(v1, axis=1)
print(
    f"p = 1 speed |v|: {speed[inside].mean():.2f} on average for the {inside.sum()} source "
    f"points inside the target, {speed[~inside].mean():.2f} for the {(~inside).sum()} outside"
)

fig, axes = plt.subplots(1, 2, figsize=(10, 5))
show_pair(axes[0], "W2: arrows to the barycentric targets")
axes[0].quiver(*x.T, *v2.T, angles="xy", scale_units="xy", scale=1, width=0.004, color="k")
show_pair(axes[1], "W1: mean unit direction of each point's mass (×3)")
axes[1].quiver(*x.T, *(3 * v1).T, angles="xy", scale_units="xy", scale=1, width=0.004, color="k")
axes[0].legend(loc="lower right", fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# W2 moves *every* point (the whole cloud must shift and spread), while W1
# moves only the mass that has to go somewhere: where the silhouettes overlap
# the cheapest plan leaves as much mass in place as the target can take there.
# A W1 velocity is a mean of unit vectors, so its length is at most 1 and
# tells the fraction of the point's mass that moves in one direction. Here
# the target has almost twice as many pixels, so each source pixel in the
# overlap keeps about half its mass and sends the rest outwards. The pixel
# strategy uses p = 1 (paper Eq. 9).
#
# The plan itself is sparse for the exact solver: each source point sends its
# mass to one or two target points. The lines below are the plan's support.

# %%
plan = w2.plan.tocoo()
print(f"exact W2 plan: {plan.nnz} non-zeros for {len(x)} x {len(y)} entries")
fig, ax = plt.subplots(figsize=(5, 5))
show_pair(ax, "support of the exact W2 plan")
segments = np.stack([x[plan.row], y[plan.col]], axis=1)
for (x0, y0), (x1, y1) in segments[:: max(1, len(segments) // 400)]:
    ax.plot([x0, x1], [y0, y1], "k-", lw=0.4, alpha=0.5)
plt.show()

# %% [markdown]
# ## Entropic transport: the blur
#
# `solver="sinkhorn"` adds an entropy term (the paper's Eq. 5, written with
# the relative entropy to the product of the marginals),
#
# $$\min_{P} \sum_{i,j} P_{ij}\, \|x_i - y_j\|^p
# + \varepsilon\, \mathrm{KL}(P \,\|\, a \otimes b), \qquad
# \varepsilon = \text{blur}^p$$
#
# (pixels to the power p). Its plan is unique and spreads each point's mass
# over a neighbourhood of about `blur` pixels, so the barycentric targets
# contract towards the interior of the target; as blur → 0 the cost tends to
# the exact one.

# %%
blurs = [16.0, 4.0, 1.0]
entropic = {
    blur: otsil.transport(x, a, y, b, p=2, solver="sinkhorn", blur=blur, tol=1e-6) for blur in blurs
}


def cosine(u, v):
    return float(np.sum(u * v) / (np.linalg.norm(u) * np.linalg.norm(v)))


for blur, r in entropic.items():
    print(
        f"blur {blur:4.1f} px: cost {r.cost:8.3f} (exact {w2.cost:.3f}), "
        f"cosine with exact gradient {cosine(r.gradient, w2.gradient):.4f}, "
        f"{r.iterations} sweeps, {r.seconds * 1e3:.0f} ms"
    )

fig, axes = plt.subplots(1, len(blurs) + 1, figsize=(14, 3.8))
for ax, (name, r) in zip(
    axes, [("exact", w2), *[(f"blur {k:g} px", v) for k, v in entropic.items()]], strict=True
):
    show_pair(ax, f"{name}: barycentric targets")
    ax.scatter(*r.barycenter.T, s=4, c="k")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## The plan is not unique on a grid
#
# Pixel centres sit on a lattice, so many pairs of points are at exactly the
# same distance and many plans reach the same optimal cost — for p = 1
# massively so. The exact solver returns *one* of them, and the gradient is the
# gradient of *that* plan. Listing the target points in another order is
# enough to get a different optimal plan.

# %%
rng = np.random.default_rng(0)
order = rng.permutation(len(y))
for p in (1, 2):
    r_a = otsil.transport(x, a, y, b, p=p, solver="exact")
    r_b = otsil.transport(x, a, y[order], b[order], p=p, solver="exact")
    moved = np.linalg.norm(r_a.gradient - r_b.gradient, axis=1) > 1e-9
    print(
        f"p = {p}: costs differ by {abs(r_a.cost - r_b.cost):.1e}; gradients: cosine "
        f"{cosine(r_a.gradient, r_b.gradient):.4f}, differ at {moved.sum()} of {len(x)} points"
    )
    s_a = otsil.transport(x, a, y, b, p=p, solver="sinkhorn", blur=1.0, tol=1e-9)
    s_b = otsil.transport(x, a, y[order], b[order], p=p, solver="sinkhorn", blur=1.0, tol=1e-9)
    print(f"        entropic (blur 1 px): cosine {cosine(s_a.gradient, s_b.gradient):.9f}")

# %% [markdown]
# The cost agrees to rounding error but the gradient changes at many points:
# the cost is not differentiable at such configurations, and the solver hands
# back one element of its subdifferential. The entropic plan is unique, so its
# gradient does not depend on the order. In a morph (notebook 5) the
# difference hardly matters: the integrator averages the velocities over
# iterations and neighbouring vertices.

# %% [markdown]
# ## Exercises
#
# 1. Add a tiny random jitter to the source
#    (`x + 1e-3 * rng.standard_normal(x.shape)`) and repeat the
#    non-uniqueness experiment. Do the two exact solves now agree? Why?
# 2. For p = 1, plot the entropic velocity field for blur 1, 4 and 16 px. What
#    happens to the points in the overlap, which do not move in the exact W1
#    solution?
# 3. Move the whole target by (5, 0) pixels (`y + [5.0, 0.0]`). What is the
#    change of the W2 cost, and what is the mean of the W2 velocity? Derive
#    both on paper first.
