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
# # Figure 2 — starting and stopping transients over a rigid floor
#
# Capart (2023), section 5, in the conditions of Parez, Aharonov & Toussaint (2016):
# `H = 9.6 m`, `D = H/96`, `theta = 17 deg`, `mu_w = 0`, `tan_phi_c = 0.26`, `chi = 1.51`.
#
# * (a,b) fragile bed (`tan_phi_e = tan_phi_c`) from rest: the layer jumps to the floor at
#   once and accelerates at constant thickness — the series solution (5.3)–(5.6);
# * (c,d) brittle bed (`tan_phi_e = 0.28`): gradual erosion, `h ∝ t^(2/3)` — the similarity
#   solution (5.17)–(5.18) — until the front meets the floor at `t_f = 33.3 s`, then the series;
# * (e,f) stopping: the steady floor-bound flow at 17 deg tilted to 0 — bypass at constant `h`
#   (series) until the basal shear rate vanishes at `t_d`, then detrainment while decelerating
#   until arrest at `t_a`: the stopping approximation (5.22).
#
# Lines are the analytic solutions, dots the moving-grid simulation. Run as a script with
# `python notebooks/fig2_parez_transients.py [--quick] [--out DIR]` (or set
# `LCP_BASAL_QUICK=1`, `LCP_BASAL_FIGURES_OUT=DIR`).

# %%
from lcp_basal.figures import fig2, notebook_args

QUICK, OUT = notebook_args()
print(f"quick mode: {QUICK}; output directory: {OUT}")

# %% [markdown]
# ## Simulations, analytic solutions and key numbers
# `t_d` is read where the simulated basal shear rate reaches 0 and `t_a` where the surface
# velocity does (each extrapolated linearly from the last two samples); the analytic values
# are the first zeros of the series' basal shear rate and surface velocity.

# %%
data = fig2.compute(quick=QUICK)
print(data.table)

# %%
stop = data.table
print(f"stopping: t_d = {stop['t_d'].model:.4f} s simulated, {stop['t_d'].reference:.4f} s "
      f"analytic; t_a = {stop['t_a'].model:.4f} s simulated, {stop['t_a'].reference:.4f} s "
      "analytic")

# %% [markdown]
# ## The figure

# %%
OUT.mkdir(parents=True, exist_ok=True)
png = fig2.plot(data, OUT / "fig2.png")
csv_path, md_path = data.table.write(OUT / "fig2")
print(png, csv_path, md_path)

# %% [markdown]
# ## A closer look at (e,f): the thickness during detrainment
# The stopping approximation assumes that the profile keeps the shape it had at `t_d` while
# it thins; the simulation is not bound by that. Their thicknesses differ by a fraction of a
# percent of `H` — the "small deviations" of section 5.3.

# %%
import numpy as np  # noqa: E402

from lcp_basal.figures._common import STYLE, pyplot, save  # noqa: E402

row = data.rows["stop"]
t = np.linspace(0.0, row.case.t_end, 351)
plt = pyplot()
with plt.rc_context(STYLE):
    fig, ax = plt.subplots(figsize=(4.6, 3.2), constrained_layout=True)
    ax.plot(t, row.analytic.ref.h(t), "k-", label="stopping approximation (5.22)")
    ax.plot(row.result.t, row.result.h, "--", color="tab:red", label="simulated")
    for x, name in ((row.analytic.t_d, "$t_d$"), (row.analytic.t_a, "$t_a$")):
        ax.axvline(x, color="0.5", lw=0.8, ls=":")
        ax.text(x, 0.5, " " + name, fontsize=8, color="0.3")
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel("flow thickness $h$ [m]")
    ax.set_xlim(0.0, row.case.t_end)
    ax.set_ylim(0.0, 10.0)
    ax.legend(loc="upper right")
    print(save(fig, OUT / "fig2_stop_thickness.png"))
