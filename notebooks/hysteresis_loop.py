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
# # The hysteresis loop of section 4, computed
#
# Section 4 describes in words what a slow change of inclination does to a flow over a
# brittle bed between walls: it grows along the entrainment locus
# `h_e = (tan theta - tan phi_e) W / mu_w` while the channel steepens, bypasses at constant
# depth when it turns back, and detrains along the critical locus
# `h_c = (tan theta - tan phi_c) W / mu_w` — a loop in the (tan theta, h) plane. Here the
# loop is simulated with the Trento parameters (`tan phi_c = 0.55`, `tan phi_e = 0.70`,
# `W = 50 mm`, `mu_w = 0.30`): theta from 34 deg (below `phi_e`) up to 41.4 deg, held 60 s,
# then down to 27 deg (below `phi_c`).

# %%
from lcp_basal.figures import hysteresis, notebook_args

QUICK, OUT = notebook_args()
print(f"quick mode: {QUICK}; output directory: {OUT}")
print("schedule (t [s], theta [deg], ramp [s]):", hysteresis.SCHEDULE)

# %%
data = hysteresis.compute(quick=QUICK)
print(data.table)

# %% [markdown]
# Reading the table: the flow starts at `tan phi_e`; it lags the rising entrainment locus by
# about 1–2 % (the ramp is slow but not infinitely slow) and sits on it after the hold; the
# bypass stage keeps `h` constant to the last digit; detrainment begins close to where
# `h_c(theta)` comes down to that depth (a little later: the decelerating flow's inertia keeps
# `gamma_b > 0` a little longer) and follows `h_c` within a fraction of a percent, down to arrest
# at `tan phi_c`.

# %%
OUT.mkdir(parents=True, exist_ok=True)
print(hysteresis.plot(data, OUT / "hysteresis.png"), *data.table.write(OUT / "hysteresis"))
