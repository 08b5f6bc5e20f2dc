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
# # A regime map and the hysteresis width, from parameter sweeps
#
# A brittle bed between walls (the Trento parameters of `trento-brittle-start`:
# `tan phi_c = 0.55`, `W = 50 mm`, `mu_w = 0.30`) tilted from rest. Section 4 of Capart (2023)
# says where such a column ends up: below `tan theta = tan phi_e` the bed stays at rest; above
# it the flow erodes until its thickness reaches the entrainment locus
# `h_e = (tan theta - tan phi_e) W / mu_w`. One `lcp_basal.sweep` over
# (`protocol.theta_deg`, `bed.tan_phi_e`) maps that, member by member, and the map is drawn with
# the analytic loci over it.
#
# The second part measures the **hysteresis width**: a slow ramp of the inclination up and
# back down starts the flow at `tan phi_e` and stops it at `tan phi_c`, so the width of the loop
# in `tan theta` is `tan phi_e - tan phi_c`. A zip sweep over `tan phi_e` runs one up-down ramp
# per value.

# %%
import json
import math

import numpy as np

import lcp_basal
from lcp_basal.figures import notebook_args
from lcp_basal.regime_map import loci_of, plot_regime_map
from lcp_basal.sweep import member_result

QUICK, OUT = notebook_args()
OUT.mkdir(parents=True, exist_ok=True)
# the quick mode's members take milliseconds: run them here rather than start worker
# processes (each pays the first-run imports); the full mode uses every CPU
ENGINE = "serial" if QUICK else "processes"
print(f"quick mode: {QUICK}; output directory: {OUT}; engine: {ENGINE}")

# %% [markdown]
# ## The regime map
# Each member is a run of `t_end` seconds from rest. The sweep writes every member into
# `OUT/regime-sweep/` as it finishes; rerunning this cell recomputes nothing.

# %%
THETA = [float(v) for v in np.linspace(34.0, 46.0, 5 if QUICK else 13)]
TAN_E = [0.6, 0.7, 0.8] if QUICK else [0.6, 0.65, 0.7, 0.75, 0.8, 0.85]
RUN = dict(t_end=4.0, dt=0.1, cells=20) if QUICK else dict(t_end=8.0, dt=0.04, cells=30)
ds = lcp_basal.sweep("trento-brittle-start",
                     {"protocol.theta_deg": THETA, "bed.tan_phi_e": TAN_E},
                     out=OUT / "regime-sweep", engine=ENGINE, progress=False, **RUN)
print(ds.final_mode.to_pandas() if hasattr(ds, "to_pandas") else ds.final_mode.values)

# %% [markdown]
# How close each flowing member ends to `h_e` (a run long against `t_c` ends on it; the
# quick mode's 4 s do not quite get there at the steep end):

# %%
doc = json.loads(ds.attrs["scene_json"])
rows = []
for te in TAN_E:
    gaps = []
    for th in THETA:
        h_e, _ = loci_of(doc, {"protocol.theta_deg": th, "bed.tan_phi_e": te})
        h = float(ds.h_final.sel({"protocol.theta_deg": th, "bed.tan_phi_e": te}))
        if math.isfinite(h_e) and h_e > 0.0:
            gaps.append(abs(h / h_e - 1.0))
    rows.append((te, len(gaps), max(gaps) if gaps else math.nan))
    print(f"tan phi_e = {te:g}: {len(gaps)} flowing members, largest |h/h_e - 1| = "
          f"{rows[-1][2]:.3f}")
png = plot_regime_map(ds, OUT / "regime_map.png")
print(png)

# %% [markdown]
# ## The hysteresis width from up-down ramps
# The inclination rises from 28 deg (below `phi_c`) to 41.4 deg, is held, and comes back down to
# 27 deg, slowly against the adjustment time (`t_c` is a few seconds). The flow starts when
# `tan theta` passes `tan phi_e` and arrests (`t_a`, read from the run) when it comes back to
# `tan phi_c`.

# %%
T_UP, T_HOLD, T_DOWN = (80.0, 20.0, 150.0) if QUICK else (400.0, 60.0, 780.0)
SCHEDULE = ((0.0, 28.0, 0.0), (10.0, 41.4, T_UP), (10.0 + T_UP + T_HOLD, 27.0, T_DOWN))
base = lcp_basal.builtin_scene("trento-brittle-start")
ramp = base.replace(protocol=lcp_basal.Protocol.steps(SCHEDULE), name="trento-up-down",
                    run=lcp_basal.RunSettings(t_end=20.0 + T_UP + T_HOLD + T_DOWN, dt=0.5,
                                              cells=40))
loop_out = OUT / "hysteresis-sweep"
hy = lcp_basal.sweep(ramp, {"bed.tan_phi_e": [0.6, 0.65, 0.7]}, mode="zip", out=loop_out,
                     engine=ENGINE, progress=False, **(dict(dt=0.5, cells=40) if QUICK else
                                        dict(dt=0.1, cells=100)))

width_rows = []
for k, te in enumerate(hy["bed.tan_phi_e"].values):
    res = member_result(loop_out, str(hy.member_key.values[k]))
    onset = float(res.t[np.argmax(res.h > 0.0)])
    tan_on = math.tan(ramp.protocol.theta(onset))
    tan_off = math.tan(ramp.protocol.theta(float(hy.t_a.values[k])))
    width_rows.append((float(te), tan_on, tan_off, tan_on - tan_off, float(te) - 0.55))
    print(f"tan phi_e = {te:g}: starts at tan theta = {tan_on:.4f}, arrests at {tan_off:.4f}: "
          f"width {tan_on - tan_off:.4f} (section 4: {float(te) - 0.55:.4f})")

# %%
lines = ["**Regime map (trento-brittle-start): how close the flowing members end to h_e**", "",
         "| tan phi_e | flowing members | max abs(h/h_e - 1) |", "|---|---|---|"]
lines += [f"| {te:g} | {n} | {gap:.3f} |" for te, n, gap in rows]
lines += ["", "**Hysteresis width from up-down ramps**", "",
          "| tan phi_e | onset tan theta | arrest tan theta | width | tan phi_e - tan phi_c |",
          "|---|---|---|---|---|"]
lines += [f"| {te:g} | {on:.4f} | {off:.4f} | {w:.4f} | {ref:.4f} |"
          for te, on, off, w, ref in width_rows]
(OUT / "regime_map.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
print("\n".join(lines))
