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
# # Figure 3(d–f) — model velocity profiles of the section 6 experiments
#
# * (d) Columbia, fragile bed from rest at 27.4 deg (`columbia-fragile-start`): the layer jumps
#   to `h_c/2` and deepens towards `h_c` with `gamma_b = 0`;
# * (e) Trento, brittle bed from rest at 41.4 deg (`trento-brittle-start`): gradual erosion at
#   `gamma_b = gamma_max(h)`, tapering off at the shallower entrainment-locus depth `h_e`
#   (dashed), not at the critical-base steady depth `h_c` (solid);
# * (f) Columbia, steady flow at 27.4 deg lowered to 25.8 deg (`columbia-decelerating`; the
#   initial inclination is our choice, the paper does not give it).
#
# Profiles every 120 ms, coloured by `t/t_c` from 0 (red) to 1.5 (blue). The measured
# profiles of panels (a–c) are not public and are not reproduced.

# %%
from lcp_basal.figures import fig3, notebook_args

QUICK, OUT = notebook_args()
print(f"quick mode: {QUICK}; output directory: {OUT}")

# %%
data = fig3.compute(quick=QUICK)
print(data.table)

# %% [markdown]
# The approach to the steady state: after `1.5 t_c` the Columbia start is within about 1 % of
# `h_c` and the Trento start within about 2 % of `h_e`, which is only 55 % of `h_c`.

# %%
t = data.table
print(f"Columbia start: h/h_c = {t['fragile_h_1.5tc'].model:.4f} at 1.5 t_c; "
      f"Trento start: h/h_e = {t['brittle_h_1.5tc'].model:.4f} at 1.5 t_c; "
      f"Columbia deceleration: h/h_c = {t['decelerating_h_1.5tc'].model:.4f} at 1.5 t_c")

# %%
OUT.mkdir(parents=True, exist_ok=True)
print(fig3.plot(data, OUT / "fig3.png"), *data.table.write(OUT / "fig3"))
