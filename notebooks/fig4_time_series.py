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
# # Figure 4 — normalised time series, and the short-time power laws
#
# Surface velocity, discharge, thickness and maximum shear rate of the three section 6 runs,
# each divided by its value in the *critical-base* steady state (depth `h_c` of the final
# inclination, `gamma_b = 0`), against `t/t_c` (6.1). Blue: fragile start; red: brittle start;
# green: deceleration. Dashed red: the wall-free similarity solution (5.17)–(5.18) with
# `q = (3/5) h u_s`, `gamma_max = (3/2) u_s / h`.
#
# The second figure fits the power laws `u_s ∝ t`, `h ∝ t^(2/3)`, `q ∝ t^(5/3)`,
# `gamma_max ∝ t^(1/3)` as log–log slopes of the simulated brittle start, decade by decade.

# %%
from lcp_basal.figures import fig4, notebook_args, short_time

QUICK, OUT = notebook_args()
print(f"quick mode: {QUICK}; output directory: {OUT}")

# %%
data = fig4.compute(quick=QUICK)
print(data.table)

# %% [markdown]
# The fragile jump: the first step of a run lands above `h_c/2` (the layer keeps deepening
# like `sqrt(t)` after the jump); single steps of `1e-4` and `1e-5` s extrapolate to `h_c/2`.

# %%
j = data.jump
print(f"h(dt) / h_c = {j['h'][0] / j['h_c']:.5f} (dt = {j['dts'][0]:g} s), "
      f"{j['h'][1] / j['h_c']:.5f} (dt = {j['dts'][1]:g} s) -> h(0+)/h_c = "
      f"{j['h0'] / j['h_c']:.5f}")

# %% [markdown]
# Why the red curve of panel (d) tends to 1 although the brittle flow stays at `h_e < h_c`:
# the interior maximum of the stationary shear rate `eta^(1/2) (Gamma (1 - eta) + gamma_b)`
# is `2 (Gamma + gamma_b)^(3/2) / (3^(3/2) Gamma^(1/2))`, and with (4.2)
# `Gamma + gamma_b = (g_perp h)^(1/2) (tan theta - tan phi_c) / (chi D)`, so that maximum is
# `2 Gamma_c / 3^(3/2)` for *every* stationary depth at a given inclination (as long as the
# maximum is inside the layer). Numerically:

# %%
import numpy as np  # noqa: E402

from lcp_basal.figures.experiments import steady_scales  # noqa: E402

scene, _, scales = data.cases["brittle"]
for h in np.linspace(scene.h_e(0.0), scene.h_c(0.0), 5):
    s = steady_scales(scene, h)
    print(f"h = {1e3 * h:6.2f} mm: steady max shear rate = {s.max_shear_rate:.4f} 1/s "
          f"(critical-base value {scales.max_shear_rate:.4f} 1/s)")

# %%
OUT.mkdir(parents=True, exist_ok=True)
print(fig4.plot(data, OUT / "fig4.png"), *data.table.write(OUT / "fig4"))

# %% [markdown]
# ## Short-time power laws
# The brittle start runs on geometric time steps, so that the fitted slopes measure the
# physics: they converge to the similarity exponents as `t -> 0` (wall friction matters only
# once `h` is a sizeable fraction of `h_e`); the wall-free Parez case is exact.

# %%
short = short_time.compute(quick=QUICK)
print(short.table)
print(short_time.plot(short, OUT / "fig4_short_time.png"),
      *short.table.write(OUT / "fig4_short_time"))
