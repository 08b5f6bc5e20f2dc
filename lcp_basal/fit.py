r"""Calibration: fit scene parameters (χ, tan φe, ...) to measured h(t), u(t) and profiles.

>>> import lcp_basal                                                   # doctest: +SKIP
>>> obs = lcp_basal.read_observations("trento-run.csv")
>>> fr = lcp_basal.fit("trento-brittle-start", obs, ["grains.chi", "bed.tan_phi_e"],
...                    t_end=2.0, cells=100)
>>> fr.values, fr.stderr                                               # estimates, 1 sigma
>>> fr.write("fit-out")       # fit.json, fitted.toml (for lcp-basal run), fit.png

Observations
------------
*Time series* of any of :data:`QUANTITIES` (thickness ``h`` [m], ``surface_velocity`` [m/s],
``discharge`` per unit width [m^2/s], ``basal_shear_rate`` and ``max_shear_rate`` [1/s]) at
sample times ``t`` [s], each value with its 1σ uncertainty, and optionally *velocity profiles*
``u(y)`` [m/s] at given times, ``y`` [m] the depth below the free surface (the paper's
coordinate), each point with its uncertainty.

CSV layout (:func:`read_observations`): one header row of ``name [unit]`` columns, the time
first, then for each quantity its value and its uncertainty column ``<name>_sigma``, one row
per sample time, no empty cells::

    t [s],h [m],h_sigma [m],surface_velocity [m/s],surface_velocity_sigma [m/s]
    0.015,0.00121,0.000024,0.0412,0.00082
    ...

Profiles go in a second CSV (``profiles=``) in long form, rows grouped by time::

    t [s],y [m],u [m/s],u_sigma [m/s]

Units must be the SI units above (``m2/s`` and ``s^-1`` are accepted spellings); a column in
other units (``mm``, ``cm/s``) is refused with the conversion to make. A netCDF file (``.nc``,
read with xarray) holds the same: variables named as the quantities with ``units`` attributes on
a ``t`` coordinate, ``<name>_sigma`` beside each, and for profiles ``u`` and ``u_sigma`` on
``(t_profile, y)``. Refused before any simulation: NaN or infinite values, times not strictly
increasing, negative times or times after the run, a missing or non-positive uncertainty,
unknown columns.

Observation operators
---------------------
The model is observed as experiments measure (``operator="experiment"``, the default), with
the definitions of the paper's section 6 (Capart 2023, after Capart & Fraccarollo 2011 and
Larcher et al. 2018): the model's velocity profile at each sample time is averaged over the
measurement bins ``[k dz, (k+1) dz]`` (``dz = 2 mm``, the paper's PTV bins); the *surface
velocity* is the top bin's; the *thickness* is the depth where the bin profile drops to 2 % of
it (linear between bin centres); the *discharge* is ``∫ u dy`` of the bin profile down to that
depth; the *maximum shear rate* is the top decile of the discrete shear rates ``Δu/Δy`` between
bin centres above that depth, read as the mean rate over the tenth of the depth where it is
highest (a continuous reading; the 90th percentile of the set would jump when the set gains a
member, see :func:`_top_decile`) (:func:`experiment_quantities`). The basal shear rate has no experimental
definition and is the model's own. ``operator="exact"`` compares the model's own quantities
(the moving grid's ``h``, ``u(0)``, ``q``, ``γ̇b``, ``γ̇max``) instead. Profile data are compared
with the model profile interpolated at their depths (zero below the layer).

Method
------
Bounded weighted least squares (:func:`scipy.optimize.least_squares`, trust-region
reflective) on ``r_i = (model_i - data_i) / sigma_i`` over the parameters in their own units
(scaled by the starting values). Sensitivities are forward finite differences (relative step
``rel_step``, 1e-6 by default: the exact pair ``moving_grid``/``enumeration`` with fixed steps
gives outputs smooth in the parameters to round-off), the ``p`` perturbed runs of each Jacobian
computed in parallel on the sweep engine's workers (a process pool, or Dask: ``engine``,
``workers``, ``scheduler`` as for :func:`lcp_basal.sweep`; the scene values are set as the sweep
sets them). Fixed time steps are used (the scene's ``dt``
unless given): error-controlled steps change their sequence discretely with the parameters,
which finite differences would read as noise.

Uncertainties come from the Jacobian at the optimum: covariance ``(J'J)^-1`` of the weighted
residuals (the data's uncertainties taken as given; ``reduced_chi2`` says whether they are
consistent with the misfit), standard errors and correlations from it. Identifiability is read
from the singular value decomposition of the Jacobian in relative parameter units
(``J diag(x)``): each right singular vector is a combination of relative parameter changes
determined to ``1/s_k``; a combination known to worse than :data:`IDENTIFIABLE_REL` (10 %) is
*not identifiable* from these data. Such a fit is reported with ``identifiable = False``, the
combinations that are, and an :class:`~lcp_basal.errors.IdentifiabilityWarning`; its standard
errors are then those of the ill-determined directions (large or infinite), not a confident
estimate.

Parameters that the scene defines away are refused with the reason: ``bed.tan_phi_e`` on a
fragile bed (``tan_phi_e = tan_phi_c`` there by definition, so no data can identify it
separately).
"""

from __future__ import annotations

import csv
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import IdentifiabilityWarning, SceneError, SettingError

__all__ = ["QUANTITIES", "UNITS", "Series", "ProfileData", "Observations", "read_observations",
           "observe", "experiment_quantities", "synthetic_observations", "fit", "FitResult",
           "IDENTIFIABLE_REL"]

#: Observable time series and their SI units.
QUANTITIES = {"h": "m", "surface_velocity": "m/s", "discharge": "m^2/s",
              "basal_shear_rate": "1/s", "max_shear_rate": "1/s"}
#: Accepted spellings of each unit.
UNITS = {"s": ("s",), "m": ("m",), "m/s": ("m/s", "m s^-1", "m s-1"),
         "m^2/s": ("m^2/s", "m2/s", "m**2/s", "m^2 s^-1", "m2 s-1"),
         "1/s": ("1/s", "s^-1", "s-1", "/s")}
#: Long names (figures, messages).
LONG = {"h": "thickness h", "surface_velocity": "surface velocity", "discharge": "discharge q",
        "basal_shear_rate": "basal shear rate", "max_shear_rate": "maximum shear rate",
        "u": "velocity u(y)"}
#: A combination of relative parameter changes determined to worse than this (1σ) is not
#: identifiable from the data.
IDENTIFIABLE_REL = 0.1
#: The experiment operator's 2 % rule and top decile (paper section 6).
EDGE_FRACTION = 0.02
TOP_PERCENTILE = 90.0
#: The paper's PTV bin height [m].
BIN_DZ = 2e-3


# ----------------------------------------------------------------------------------------------
# observations
@dataclass(frozen=True)
class Series:
    """One observed time series: ``name`` in :data:`QUANTITIES`, sample times ``t`` [s],
    values and 1σ uncertainties ``sigma`` in the quantity's SI unit."""

    name: str
    t: np.ndarray
    value: np.ndarray
    sigma: np.ndarray


@dataclass(frozen=True)
class ProfileData:
    """One observed velocity profile at time ``t`` [s]: depths ``y`` [m] below the surface,
    velocities ``u`` [m/s] and their 1σ uncertainties ``sigma`` [m/s]."""

    t: float
    y: np.ndarray
    u: np.ndarray
    sigma: np.ndarray


def _check_samples(where, t, value, sigma, times_name="t"):
    t, value, sigma = (np.asarray(a, dtype=float).reshape(-1) for a in (t, value, sigma))
    if not (t.size == value.size == sigma.size) or t.size == 0:
        raise SettingError(f"{where}: {t.size} times, {value.size} values and {sigma.size} "
                           "uncertainties; give one value and one uncertainty per time (at "
                           "least one)")
    for label, a in ((times_name, t), ("value", value), ("sigma", sigma)):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise SettingError(f"{where}: {label} is NaN or infinite at row(s) "
                               f"{bad[:5].tolist()}; remove those samples or fill them in")
    if np.any(sigma <= 0):
        i = int(np.argmax(sigma <= 0))
        raise SettingError(f"{where}: uncertainty {sigma[i]} at row {i} must be > 0 (a 1-sigma "
                           "measurement error in the quantity's unit)")
    return t, value, sigma


@dataclass(frozen=True)
class Observations:
    """Observed series and profiles (see the module docstring). Checked on construction."""

    series: tuple = ()
    profiles: tuple = ()

    def __post_init__(self):
        series, profiles = [], []
        names = set()
        for s in self.series:
            if s.name not in QUANTITIES:
                raise SettingError(f"unknown observed quantity {s.name!r}; observable series are "
                                   f"{list(QUANTITIES)}")
            if s.name in names:
                raise SettingError(f"the quantity {s.name!r} is observed twice; merge its "
                                   "samples into one series")
            names.add(s.name)
            t, v, sg = _check_samples(f"series {s.name!r}", s.t, s.value, s.sigma)
            if np.any(np.diff(t) <= 0):
                i = int(np.argmax(np.diff(t) <= 0))
                raise SettingError(f"series {s.name!r}: times are not strictly increasing at row "
                                   f"{i + 1} (t = {t[i]} then {t[i + 1]} s); sort the samples "
                                   "by time and merge repeated times")
            series.append(Series(s.name, t, v, sg))
        last = -math.inf
        for p in self.profiles:
            y, u, sg = _check_samples(f"profile at t = {p.t} s", p.y, p.u, p.sigma, "y")
            if not math.isfinite(p.t) or p.t <= last:
                raise SettingError(f"profile times must be finite and strictly increasing; got "
                                   f"t = {p.t} s after {last} s")
            if np.any(y < 0):
                raise SettingError(f"profile at t = {p.t} s: depth y = {y.min()} m < 0; y is the "
                                   "depth below the free surface (>= 0)")
            last = float(p.t)
            profiles.append(ProfileData(float(p.t), y, u, sg))
        if not series and not profiles:
            raise SettingError("no observations: give at least one series or one profile")
        for obj in series:
            if obj.t[0] < 0:
                raise SettingError(f"series {obj.name!r}: time {obj.t[0]} s < 0; times are "
                                   "counted from the start of the run")
        object.__setattr__(self, "series", tuple(series))
        object.__setattr__(self, "profiles", tuple(profiles))

    @property
    def size(self) -> int:
        """Number of observed values (residuals)."""
        return sum(s.t.size for s in self.series) + sum(p.y.size for p in self.profiles)

    @property
    def times(self) -> np.ndarray:
        """Every time at which the model must be read [s] (sorted, unique)."""
        ts = [s.t for s in self.series] + [np.array([p.t]) for p in self.profiles]
        return np.unique(np.concatenate(ts))

    def data(self) -> np.ndarray:
        """The observed values, in the order of :func:`observe`."""
        return np.concatenate([s.value for s in self.series] + [p.u for p in self.profiles])

    def sigma(self) -> np.ndarray:
        """The uncertainties, in the order of :func:`observe`."""
        return np.concatenate([s.sigma for s in self.series] + [p.sigma for p in self.profiles])

    def check_times(self, t_end: float) -> None:
        """Refuse times outside ``[0, t_end]`` (the run)."""
        late = self.times[self.times > t_end * (1 + 1e-12)]
        if late.size:
            raise SettingError(f"observation time {late[0]} s is after the end of the run "
                               f"(t_end = {t_end} s); pass a t_end that covers the data or drop "
                               "the later samples")


def _unit(where, column, got, want):
    if got not in UNITS[want]:
        raise SettingError(f"{where}: column {column!r} is in [{got}], expected [{want}] (SI; "
                           f"accepted spellings {list(UNITS[want])}); convert the values, e.g. "
                           "mm -> m divide by 1000, cm/s -> m/s divide by 100")


def _header(where, header):
    cols = []
    for h in header:
        h = h.strip()
        if "[" not in h or not h.endswith("]"):
            raise SettingError(f"{where}: header {h!r} has no unit; write every column as "
                               "'name [unit]', e.g. 'h [m]' (see lcp_basal.fit)")
        name, unit = h[:-1].split("[", 1)
        cols.append((name.strip(), unit.strip()))
    return cols


def _read_csv(path):
    where = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise SettingError(f"cannot read observations {where!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise SettingError(f"{where} is not UTF-8 text; save the CSV as UTF-8") from None
    if len(rows) < 2:
        raise SettingError(f"{where}: needs a header row and at least one data row")
    cols = _header(where, rows[0])
    data = []
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(cols):
            raise SettingError(f"{where}: line {k} has {len(r)} cells, the header {len(cols)}")
        try:
            data.append([float(c) if c.strip() else math.nan for c in r])
        except ValueError:
            bad = next(c for c in r if not _is_float(c))
            raise SettingError(f"{where}: line {k} has {bad!r}, not a number") from None
    arr = np.array(data, dtype=float)
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        i, j = bad[0]
        raise SettingError(f"{where}: line {i + 2}, column {cols[j][0]!r} is empty, NaN or "
                           "infinite; every cell must be a finite number (remove the sample)")
    return where, cols, arr


def _is_float(c):
    try:
        float(c)
        return True
    except ValueError:
        return False


def read_observations(path, profiles=None) -> Observations:
    """Observations from a CSV or netCDF file (layout in the module docstring), and optionally
    profiles from a second CSV. Raises :class:`~lcp_basal.errors.SettingError` naming the
    file, row or column at fault."""
    path = Path(path)
    if path.suffix.lower() in (".nc", ".nc4", ".netcdf"):
        obs = _read_netcdf(path)
        if profiles is None:
            return obs
        return Observations(obs.series, _read_profiles_csv(Path(profiles)))
    where, cols, arr = _read_csv(path)
    names = [c[0] for c in cols]
    if names[0] != "t":
        raise SettingError(f"{where}: the first column must be the time 't [s]', got "
                           f"{names[0]!r}")
    _unit(where, "t", cols[0][1], "s")
    series = []
    for j, (name, unit) in enumerate(cols[1:], start=1):
        if name.endswith("_sigma"):
            base = name[:-len("_sigma")]
            if base not in names:
                raise SettingError(f"{where}: {name!r} has no {base!r} column beside it")
            continue
        if name not in QUANTITIES:
            raise SettingError(f"{where}: unknown column {name!r}; the observable quantities are "
                               f"{list(QUANTITIES)} (each with a '<name>_sigma' column)")
        _unit(where, name, unit, QUANTITIES[name])
        if f"{name}_sigma" not in names:
            raise SettingError(f"{where}: {name!r} has no uncertainty column '{name}_sigma "
                               f"[{QUANTITIES[name]}]'; give the 1-sigma error of every value")
        js = names.index(f"{name}_sigma")
        _unit(where, f"{name}_sigma", cols[js][1], QUANTITIES[name])
        series.append(Series(name, arr[:, 0], arr[:, j], arr[:, js]))
    profs = () if profiles is None else _read_profiles_csv(Path(profiles))
    try:
        return Observations(tuple(series), profs)
    except SettingError as exc:
        raise SettingError(f"{where}: {exc}") from None


def _read_profiles_csv(path) -> tuple:
    where, cols, arr = _read_csv(path)
    names = [c[0] for c in cols]
    want = {"t": "s", "y": "m", "u": "m/s", "u_sigma": "m/s"}
    if sorted(names) != sorted(want):
        raise SettingError(f"{where}: a profile file has the columns {list(want)} (with units "
                           f"[s], [m], [m/s], [m/s]), got {names}")
    for (name, unit) in cols:
        _unit(where, name, unit, want[name])
    col = {n: arr[:, names.index(n)] for n in want}
    t = col["t"]
    starts = np.flatnonzero(np.r_[True, np.diff(t) != 0])
    out = []
    for a, b in zip(starts, np.r_[starts[1:], t.size]):
        out.append(ProfileData(float(t[a]), col["y"][a:b], col["u"][a:b], col["u_sigma"][a:b]))
    return tuple(out)


def _read_netcdf(path) -> Observations:
    import xarray as xr
    where = str(path)
    try:
        ds = xr.open_dataset(path)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets one clear message
        raise SettingError(f"cannot read observations {where!r} as netCDF: {exc}") from None
    with ds:
        if "t" not in ds.coords and "t" not in ds:
            raise SettingError(f"{where}: needs a time coordinate 't' [s]")
        _unit(where, "t", str(ds["t"].attrs.get("units", "")).strip(), "s")
        t = np.asarray(ds["t"].values, dtype=float)
        series = []
        for name in QUANTITIES:
            if name not in ds:
                continue
            for v in (name, f"{name}_sigma"):
                if v not in ds:
                    raise SettingError(f"{where}: {name!r} has no uncertainty variable "
                                       f"'{name}_sigma'")
                _unit(where, v, str(ds[v].attrs.get("units", "")).strip(), QUANTITIES[name])
            series.append(Series(name, t, np.asarray(ds[name].values, dtype=float),
                                 np.asarray(ds[f"{name}_sigma"].values, dtype=float)))
        profs = []
        if "u" in ds:
            for v, unit in (("u", "m/s"), ("u_sigma", "m/s"), ("y", "m"), ("t_profile", "s")):
                if v not in ds:
                    raise SettingError(f"{where}: profiles need 'u', 'u_sigma' on (t_profile, y)")
                _unit(where, v, str(ds[v].attrs.get("units", "")).strip(), unit)
            y = np.asarray(ds["y"].values, dtype=float)
            for k, tp in enumerate(np.asarray(ds["t_profile"].values, dtype=float)):
                u = np.asarray(ds["u"].values[k], dtype=float)
                s = np.asarray(ds["u_sigma"].values[k], dtype=float)
                keep = np.isfinite(u) | np.isfinite(s)     # padding of shorter profiles
                profs.append(ProfileData(float(tp), y[keep], u[keep], s[keep]))
    try:
        return Observations(tuple(series), tuple(profs))
    except SettingError as exc:
        raise SettingError(f"{where}: {exc}") from None


# ----------------------------------------------------------------------------------------------
# observation operators
def _cumulative(y, u, at):
    """``U(at) = ∫_0^at u dy`` for the piecewise-linear profile ``(y, u)`` (0 below it)."""
    seg = 0.5 * (u[1:] + u[:-1]) * np.diff(y)
    U = np.r_[0.0, np.cumsum(seg)]
    at = np.clip(np.asarray(at, dtype=float), y[0], y[-1])
    i = np.clip(np.searchsorted(y, at, side="right") - 1, 0, y.size - 2)
    d = at - y[i]
    slope = (u[i + 1] - u[i]) / np.where(y[i + 1] > y[i], y[i + 1] - y[i], 1.0)
    return U[i] + u[i] * d + 0.5 * slope * d * d


def experiment_quantities(y, u, dz: float = BIN_DZ) -> dict:
    """``h``, ``surface_velocity``, ``discharge`` and ``max_shear_rate`` of one velocity
    profile as the experiments measure them (module docstring): ``u`` averaged over the bins
    ``[k dz, (k+1) dz]`` (as PTV averages the particles of a bin; 0 below the layer), the
    surface velocity the top bin's, the thickness the depth where the bin profile (at the bin
    centres, linear between them) drops to 2 % of it, the discharge ``∫ u dy`` of the bin
    profile down to there, the maximum shear rate the top decile of the discrete rates
    ``Δu/Δy`` between the bin centres above that depth (:func:`_top_decile`). Bin averages make every quantity a
    continuous function of the model's state (point samples would make ``h`` jump bin by bin).
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.size < 2 or not y[-1] > 0.0 or not u[0] > 0.0:
        return {"h": 0.0, "surface_velocity": max(float(u[0]) if u.size else 0.0, 0.0),
                "discharge": 0.0, "max_shear_rate": 0.0}
    nb = int(math.floor(y[-1] / dz)) + 2               # bins down to below the layer
    edges = dz * np.arange(nb + 1)
    ub = np.diff(_cumulative(y, u, edges)) / dz        # bin averages
    yc = edges[:-1] + 0.5 * dz                         # bin centres
    us = float(ub[0])
    edge = EDGE_FRACTION * us
    k = int(np.argmax(ub <= edge))                     # first centre at or below 2 % (exists:
    if k == 0:                                         # the last bin is below the layer)
        return {"h": 0.0, "surface_velocity": us, "discharge": 0.0, "max_shear_rate": 0.0}
    f = (ub[k - 1] - edge) / (ub[k - 1] - ub[k])
    h = float(yc[k - 1] + f * dz)
    # the bin profile is piecewise constant for the discharge: whole bins above h, then part
    full = int(min(math.floor(h / dz), nb))
    q = float(np.sum(ub[:full]) * dz + (ub[full] * (h - full * dz) if full < nb else 0.0))
    # discrete rates between bin centres, down to the crossing (the last segment in part)
    rates = (ub[:k] - ub[1:k + 1]) / dz
    lengths = np.full(k, dz)
    lengths[-1] = f * dz
    return {"h": h, "surface_velocity": us, "discharge": q,
            "max_shear_rate": _top_decile(rates, lengths)}


def _top_decile(rates, lengths) -> float:
    """The mean rate over the tenth of the layer's depth where the rate is highest (each
    discrete rate weighted by the depth it spans).

    The paper's "top decile of the discrete shear rates" read as a length-weighted mean of the
    top tenth rather than the 90th percentile of the set: the percentile of a set jumps when the
    2 % depth passes a bin centre and the set gains a member, which least squares cannot fit
    across; the weighted mean moves continuously (with ten bins in the layer both are the
    largest rate)."""
    order = np.argsort(-rates, kind="stable")
    r, w = rates[order], lengths[order]
    target = (1.0 - TOP_PERCENTILE / 100.0) * float(np.sum(w))
    if not target > 0:
        return 0.0
    before = np.r_[0.0, np.cumsum(w)[:-1]]
    take = np.clip(target - before, 0.0, w)
    return float(np.sum(r * take) / target)


def observe(result, obs: Observations, operator: str = "experiment",
            dz: float = BIN_DZ) -> np.ndarray:
    """The model's values of the observations ``obs`` from a run ``result`` (in the order of
    :meth:`Observations.data`), by the observation operator ``"experiment"`` or ``"exact"``
    (module docstring). The run must have saved a profile at every observation time for the
    experiment operator and for profile data (:func:`fit` arranges it)."""
    if operator not in ("experiment", "exact"):
        raise SettingError(f"operator = {operator!r}; choose 'experiment' (as the paper's "
                           "measurements are defined) or 'exact' (the model's own quantities)")
    out = []
    need_profiles = operator == "experiment" or obs.profiles
    prof = {}
    if need_profiles:
        saved = result.profiles
        ts = np.asarray(saved.t, dtype=float)
        for t in obs.times:
            k = int(np.argmin(np.abs(ts - t)))
            if abs(ts[k] - t) > 1e-9 * max(1.0, abs(t)):
                raise SettingError(f"the run saved no profile at t = {t} s (nearest {ts[k]} s); "
                                   "run it with save_times that include every observation "
                                   "time")
            prof[float(t)] = saved[k]
    t_run = np.asarray(result.t, dtype=float)
    for s in obs.series:
        if operator == "exact" or s.name == "basal_shear_rate":
            col = np.asarray(getattr(result, s.name), dtype=float)
            out.append(np.interp(s.t, t_run, col))
        else:
            vals = []
            for t in s.t:
                p = prof[float(t)]
                vals.append(experiment_quantities(p.y, p.u, dz)[s.name])
            out.append(np.asarray(vals))
    for pd in obs.profiles:
        p = prof[float(pd.t)]
        out.append(np.interp(pd.y, p.y, p.u, right=0.0) if len(p.y) > 1
                   else np.zeros(pd.y.size))
    return np.concatenate(out) if out else np.zeros(0)


def synthetic_observations(result, times, quantities=("h", "surface_velocity"), *,
                           noise: float = 0.02, seed: int = 0, operator: str = "experiment",
                           profile_times=(), profile_depths=None,
                           dz: float = BIN_DZ) -> Observations:
    """Observations made from a run (for tests, and to plan an experiment): the quantities at
    ``times`` [s] read by ``operator``, with Gaussian noise of relative size ``noise`` (and
    uncertainties ``noise |value|``, floored at 1e-3 of the series' largest value), seeded.
    ``result`` must have saved profiles at ``times`` (and ``profile_times``)."""
    rng = np.random.default_rng(seed)
    times = np.asarray(times, dtype=float)
    clean = Observations(tuple(Series(q, times, np.ones(times.size), np.ones(times.size))
                               for q in quantities),
                         tuple(ProfileData(float(t), np.asarray(profile_depths, dtype=float),
                                           np.ones(len(profile_depths)),
                                           np.ones(len(profile_depths)))
                               for t in profile_times))
    model = observe(result, clean, operator, dz)
    k = 0

    def noisy(size):
        """The next ``size`` model values with noise, and their uncertainties."""
        nonlocal k
        v = model[k:k + size]
        k += size
        sig = noise * np.maximum(np.abs(v), 1e-3 * np.max(np.abs(v)) + 1e-300)
        return v + sig * rng.standard_normal(v.size), sig

    series = tuple(Series(s.name, s.t, *noisy(s.t.size)) for s in clean.series)
    profiles = tuple(ProfileData(p.t, p.y, *noisy(p.y.size)) for p in clean.profiles)
    return Observations(series, profiles)


# ----------------------------------------------------------------------------------------------
# the fit
def _scene_with(base, values: dict):
    """``base`` with the TOML paths of ``values`` set (validated as the sweep validates)."""
    from .sweep import _members
    _, _, members = _members(base, {k: [v] for k, v in values.items()}, "zip")
    _, scene, reason = members[0]
    if scene is None:
        raise SceneError(reason)
    return scene


def _read_value(base, key: str) -> float:
    doc = base.to_dict()
    table, _, name = key.partition(".")
    v = doc.get(table, {}).get(name) if name else doc.get(table)
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise SettingError(f"parameter {key!r} has no numeric value in scene {base.name!r} "
                           f"(got {v!r}); give start={{{key!r}: value}}, or fit another "
                           "parameter")
    return float(v)


def _valid(base, key, value, others) -> str | None:
    try:
        _scene_with(base, {**others, key: value})
    except (SceneError, SettingError) as exc:
        return str(exc)
    return None


def _default_bound(base, key, x0, others, factor):
    """``x0 * factor`` or, where the scene refuses it, the edge of what the scene accepts
    (bisection towards ``x0``), moved a thousandth of the way back to ``x0`` (the edge itself,
    e.g. ``tan_phi_e = tan_phi_c``, is a limit the scene refuses)."""
    target = x0 * factor
    if _valid(base, key, target, others) is None:
        return target
    ok, bad = x0, target
    for _ in range(60):
        mid = 0.5 * (ok + bad)
        if _valid(base, key, mid, others) is None:
            ok = mid
        else:
            bad = mid
    return ok + 1e-3 * (x0 - ok)


@dataclass
class FitResult:
    """The outcome of :func:`fit` (see the module docstring).

    Attributes
    ----------
    params : tuple of str
        The fitted TOML paths.
    values, start, stderr : dict
        Estimates, starting values and 1σ standard errors, in the parameters' units.
    covariance, correlation : ndarray
        ``(J'J)^-1`` and its correlation matrix (parameter order of ``params``).
    chi2, dof, reduced_chi2 : float, int, float
        Weighted sum of squares at the optimum, data minus parameters, their ratio.
    identifiable : bool
        Every combination of the parameters determined to :data:`IDENTIFIABLE_REL`.
    combinations : list of dict
        Per singular direction of the relative Jacobian: ``weights`` (relative changes of each
        parameter), ``rel_uncertainty`` (1σ), ``identifiable``.
    simulations, iterations : int
        Runs made (all engines) and least-squares function evaluations.
    wall_time : float
        Wall time of the fit [s].
    scene, start_scene : Scene
        The fitted scene and the starting one.
    """

    params: tuple
    values: dict
    start: dict
    stderr: dict
    covariance: np.ndarray
    correlation: np.ndarray
    chi2: float
    dof: int
    reduced_chi2: float
    identifiable: bool
    combinations: list
    simulations: int
    iterations: int
    wall_time: float
    success: bool
    message: str
    scene: object
    start_scene: object
    observations: Observations
    operator: str
    settings: dict = field(default_factory=dict)
    model: np.ndarray | None = None
    model_start: np.ndarray | None = None

    def summary(self) -> dict:
        """A JSON-ready summary."""
        return {"params": list(self.params), "values": self.values, "start": self.start,
                "stderr": self.stderr, "correlation": self.correlation.tolist(),
                "covariance": self.covariance.tolist(), "chi2": self.chi2, "dof": self.dof,
                "reduced_chi2": self.reduced_chi2, "identifiable": self.identifiable,
                "combinations": self.combinations, "simulations": self.simulations,
                "iterations": self.iterations, "wall_time_s": self.wall_time,
                "success": self.success, "message": self.message, "operator": self.operator,
                "settings": {k: v for k, v in self.settings.items()}}

    def to_toml(self, path) -> Path:
        """Write the fitted scene as a TOML file that ``lcp-basal run`` accepts."""
        path = Path(path)
        path.write_text(self.scene.to_toml(), encoding="utf-8")
        return path

    def figure(self, path=None):
        """Data against the fitted and the starting model, with the normalised residuals;
        saved to ``path`` when given. Returns the matplotlib figure."""
        return plot_fit(self, path)

    def write(self, out, *, force: bool = False) -> dict:
        """``fit.json``, ``fitted.toml`` and ``fit.png`` in the directory ``out`` (created;
        existing files are kept unless ``force``). Returns the paths."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"summary": out / "fit.json", "scene": out / "fitted.toml",
                 "figure": out / "fit.png"}
        clash = [str(p) for p in paths.values() if p.exists()]
        if clash and not force:
            from .errors import OutputError
            raise OutputError(f"{clash[0]} exists; pass force=True (--force) to replace the "
                              "fit's files, or choose another --out")
        _atomic_text(paths["summary"], json.dumps(self.summary(), indent=2, default=float))
        _atomic_text(paths["scene"], self.scene.to_toml())
        import matplotlib.pyplot as plt
        fig = self.figure(paths["figure"])
        plt.close(fig)
        return paths


def _atomic_text(path: Path, text: str) -> None:
    import os
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _observed_run(task):
    """One run of the fit (in this process, a worker process or a Dask worker): the model's
    values of the observations, or why the run failed."""
    from .simulate import simulate
    scene, obs, operator, dz, formulation, solver, settings = task
    try:
        res = simulate(scene, formulation, solver, progress=False, **settings)
    except Exception as exc:  # noqa: BLE001 - a failed run is reported with its reason
        return None, f"{type(exc).__name__}: {exc}"
    if not res.success:
        return None, res.message
    return observe(res, obs, operator, dz), None


class _Model:
    """The runs of one fit: parameter vectors to model values, each vector run once; a batch
    (a Jacobian's perturbed runs) goes to the engine's workers together.

    The runs are the sweep engine's members without their files: the scene with the values set
    as :func:`lcp_basal.sweep` sets them, run by :func:`lcp_basal.simulate` in a worker that
    returns only the observed values (a sweep member also writes and reads back its whole
    result, ~0.3 s, ten times a short run here). The worker pool (or Dask client) lives for the
    whole fit."""

    def __init__(self, base, params, obs, operator, dz, formulation, solver, engine, workers,
                 scheduler, settings):
        from .sweep import _engine, _workers
        self.base, self.params, self.obs = base, params, obs
        self.operator, self.dz = operator, dz
        self.formulation, self.solver = formulation, solver
        # serial by default: a worker pool is started per fit, and its workers' start (import,
        # compiled kernels, ~1 s) outweighs the parallel runs unless a run takes seconds
        self.engine = "serial" if engine is None and scheduler is None else \
            _engine(engine, scheduler)
        self.workers, self.scheduler = _workers(workers), scheduler
        self.settings = settings
        self.data, self.sigma = obs.data(), obs.sigma()
        self.cache: dict = {}
        self.runs = 0
        self._pool = self._client = self._cluster = None

    def _task(self, k):
        scene = _scene_with(self.base, dict(zip(self.params, k)))
        return (scene, self.obs, self.operator, self.dz, self.formulation, self.solver,
                self.settings)

    def _map(self, tasks):
        if len(tasks) == 1 or self.engine == "serial" or self.workers == 1:
            return [_observed_run(t) for t in tasks]
        if self.engine == "dask":
            if self._client is None:
                from .sweep import _dask_client
                self._client, self._cluster = _dask_client(self.scheduler, self.workers, 10.0)
            return self._client.gather(self._client.map(_observed_run, tasks, pure=False))
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        return list(self._pool.map(_observed_run, tasks))

    def close(self):
        if self._pool is not None:
            self._pool.shutdown()
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def model(self, xs) -> list:
        """The model values (observation order) at each parameter vector of ``xs``."""
        keys = [tuple(float(v) for v in x) for x in xs]
        todo = [k for k in dict.fromkeys(keys) if k not in self.cache]
        if todo:
            for k, (m, why) in zip(todo, self._map([self._task(k) for k in todo])):
                self.cache[k] = (m, None if m is not None else
                                 f"{dict(zip(self.params, k))}: {why}")
            self.runs += len(todo)
        out = []
        for k in keys:
            m, why = self.cache[k]
            if m is None:
                raise _RunFailed(why)
            out.append(m)
        return out

    def residual(self, x) -> np.ndarray:
        return (self.model([x])[0] - self.data) / self.sigma


class _RunFailed(Exception):
    pass


def fit(scene, observations, params, *, start=None, bounds=None, formulation="moving_grid",
        solver=None, operator: str = "experiment", dz: float = BIN_DZ, t_end=None, dt=None,
        cells=None, rel_step: float = 1e-6, max_nfev: int = 60, engine: str | None = None,
        workers: int | None = None, scheduler: str | None = None,
        formulation_options=None, solver_options=None) -> FitResult:
    """Fit scene parameters to observations by bounded weighted least squares.

    Parameters
    ----------
    scene : Scene, str or path
        The scene whose parameters are fitted (its other values stay as they are).
    observations : Observations or path
        The data (:func:`read_observations` reads a path).
    params : sequence of str
        The scene's TOML paths to fit, e.g. ``["grains.chi", "bed.tan_phi_e"]``.
    start : dict, optional
        Starting values ``{path: value}``; default: the scene's own values.
    bounds : dict, optional
        ``{path: (lo, hi)}`` in the parameters' units (``None``/``inf`` for none); each bound
        must be a value the scene accepts. Default: a factor 4 around the start, pulled in to
        what the scene accepts (e.g. ``tan_phi_e > tan_phi_c``).
    formulation, solver : str
        The pair that runs the model (default ``moving_grid`` with its exact solver).
    operator : {"experiment", "exact"}
        How the model is observed (module docstring); ``dz`` [m] is the experiment's bin.
    t_end, dt, cells : float, float, int, optional
        Run settings: ``t_end`` by default the last observation time (it may not be earlier);
        ``dt`` and ``cells`` by default the scene's (fixed steps).
    rel_step : float
        Relative step of the finite differences.
    max_nfev : int
        Largest number of least-squares evaluations.
    engine, workers, scheduler : optional
        Where the runs go: ``"serial"`` (default: in this process), ``"processes"`` (a pool of
        ``workers`` for the whole fit, each Jacobian's runs in parallel), ``"dask"`` (a
        ``LocalCluster``, or the scheduler at ``scheduler``). Parallel runs pay off when a run
        takes seconds: a pool's workers take ~1 s to start (``python -m
        lcp_basal.bench.fitting``).

    Returns
    -------
    FitResult

    Raises
    ------
    SettingError, SceneError
        Before any run: unknown parameters, bounds the scene refuses, a start outside the
        bounds, observations outside the run, a parameter the scene defines away.
    """
    from scipy.optimize import least_squares
    from .scene import get_scene
    t0 = time.perf_counter()
    base = get_scene(scene)
    obs = observations if isinstance(observations, Observations) else \
        read_observations(observations)
    if isinstance(params, str):
        params = [params]
    params = tuple(params)
    if not params or len(set(params)) != len(params):
        raise SettingError(f"params = {list(params)} must name each fitted TOML path once "
                           "(e.g. ['grains.chi', 'bed.tan_phi_e'])")
    if "bed.tan_phi_e" in params and base.bed.fragile:
        raise SettingError(
            f"bed.tan_phi_e cannot be fitted on scene {base.name!r}: its bed is fragile, where "
            "tan_phi_e = tan_phi_c by definition, so no data identify tan_phi_e separately (it "
            "is not identifiable); fit grains.tan_phi_c, or make the bed brittle (bed.kind = "
            "'brittle' with a starting bed.tan_phi_e > tan_phi_c) if the data suggest an "
            "erosion threshold")
    start, bounds = start or {}, bounds or {}
    for what, given in (("start gives", start), ("bounds give", bounds)):
        for key in given:
            if key not in params:
                raise SettingError(f"{what} {key!r}, which is not among params {list(params)}")
    x0 = np.array([float(start[k]) if k in start else _read_value(base, k) for k in params])
    others0 = dict(zip(params, x0))
    why = _valid(base, params[0], x0[0], others0)
    if why is not None:
        raise SettingError(f"the start {others0} is refused by the scene: {why}")
    lo, hi = np.empty(len(params)), np.empty(len(params))
    for j, k in enumerate(params):
        others = {kk: vv for kk, vv in others0.items() if kk != k}
        b = bounds.get(k)
        if b is None:
            if x0[j] == 0.0:
                raise SettingError(f"{k} starts at 0, so the default bounds (a factor 4 around "
                                   f"the start) are empty; give bounds={{{k!r}: (lo, hi)}} "
                                   f"(--bounds {k}=LO,HI) or a non-zero start")
            lo[j] = _default_bound(base, k, x0[j], others, 0.25)
            hi[j] = _default_bound(base, k, x0[j], others, 4.0)
        else:
            try:
                blo, bhi = (math.nan if v is None else float(v) for v in b)
            except (TypeError, ValueError):
                raise SettingError(f"bounds[{k!r}] = {b!r} must be (lo, hi)") from None
            blo = -math.inf if math.isnan(blo) else blo
            bhi = math.inf if math.isnan(bhi) else bhi
            if not blo < bhi:
                raise SettingError(f"bounds[{k!r}] = ({blo}, {bhi}) needs lo < hi")
            for name, v in (("lower", blo), ("upper", bhi)):
                if math.isfinite(v):
                    why = _valid(base, k, v, others)
                    if why is not None:
                        raise SettingError(f"the {name} bound {k} = {v} is outside the scene's "
                                           f"valid range: {why}")
            lo[j], hi[j] = blo, bhi
        if not lo[j] <= x0[j] <= hi[j]:
            raise SettingError(f"the start {k} = {x0[j]} is outside its bounds "
                               f"[{lo[j]}, {hi[j]}]")
    # by default the runs end with the data (nothing later is compared)
    t_end = float(obs.times[-1] if t_end is None else t_end)
    if not t_end > 0:
        raise SettingError(f"the run would end at t = {t_end} s; observations at t > 0 (or a "
                           "t_end > 0) are needed")
    obs.check_times(t_end)
    save = [float(t) for t in obs.times if 0.0 < t <= t_end]
    settings = {"t_end": t_end, "dt": dt, "cells": cells, "save_times": save,
                "formulation_options": formulation_options, "solver_options": solver_options}
    settings = {k: v for k, v in settings.items() if v is not None}
    model = _Model(base, params, obs, operator, dz, formulation, solver, engine, workers,
                   scheduler, settings)
    scale = np.where(np.abs(x0) > 0, np.abs(x0), 1.0)

    def steps(x):
        h = rel_step * np.maximum(np.abs(x), 1e-12 * scale)
        return np.where(x + h <= hi, h, -h)     # backward at the upper bound

    def fun(u):
        return model.residual(u * scale)

    def jac(u):
        x = u * scale
        h = steps(x)
        pts = [x] + [x + h[j] * np.eye(len(x))[j] for j in range(len(x))]
        ms = model.model(pts)
        return np.column_stack([(ms[j + 1] - ms[0]) / (h[j] * model.sigma) * scale[j]
                                for j in range(len(x))])

    try:
        try:
            sol = least_squares(fun, x0 / scale, jac=jac, bounds=(lo / scale, hi / scale),
                                method="trf", x_scale=1.0, max_nfev=max_nfev, xtol=1e-10,
                                ftol=1e-12, gtol=1e-10)
        except _RunFailed as exc:
            raise SettingError(f"a run of the fit failed ({exc}); narrow the bounds, or check "
                               "that the scene runs at these values") from None
        x = sol.x * scale
        # the Jacobian at the optimum, in parameter units
        J = jac(sol.x) / scale
        m_fit = model.model([x])[0]
        m_start = model.model([x0])[0]
    finally:
        model.close()
    r = (m_fit - model.data) / model.sigma
    chi2 = float(r @ r)
    dof = int(model.data.size - len(params))
    cov, combos, identifiable = _uncertainty(J, x, params)
    sd = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    if not identifiable:
        good = [c for c in combos if c["identifiable"]]
        warnings.warn(
            f"fit of {list(params)}: not every parameter is identifiable from these data; "
            + ("identifiable combinations (relative changes): "
               + "; ".join(_combo_text(c) for c in good) if good else
               "no combination of them is determined to 10 %")
            + "; the standard errors of the others are not confident estimates",
            IdentifiabilityWarning, stacklevel=2)
    fitted = _scene_with(base, dict(zip(params, x)))
    return FitResult(
        params=params, values=dict(zip(params, map(float, x))),
        start=dict(zip(params, map(float, x0))), stderr=dict(zip(params, map(float, sd))),
        covariance=cov, correlation=corr, chi2=chi2, dof=dof,
        reduced_chi2=chi2 / dof if dof > 0 else math.nan, identifiable=identifiable,
        combinations=combos, simulations=model.runs, iterations=int(sol.nfev),
        wall_time=time.perf_counter() - t0, success=bool(sol.success), message=str(sol.message),
        scene=fitted, start_scene=_scene_with(base, dict(zip(params, x0))), observations=obs,
        operator=operator, settings={**{k: v for k, v in settings.items() if k != "save_times"},
                                     "formulation": str(formulation), "solver": str(solver),
                                     "rel_step": rel_step, "dz": dz},
        model=m_fit, model_start=m_start)


def _uncertainty(J, x, params):
    """Covariance ``(J'J)^-1`` (by SVD, infinite along directions the data do not see) and the
    singular directions of the relative Jacobian ``J diag(x)`` (module docstring)."""
    p = len(params)
    xs = np.where(x != 0, np.abs(x), 1.0)
    Jr = J * xs                                           # relative units: d(model)/d(log x)
    _, s, Vt = np.linalg.svd(Jr, full_matrices=False)
    smax = float(s[0]) if s.size else 0.0
    with np.errstate(over="ignore", divide="ignore"):
        inv_s2 = np.where(s > 1e-14 * max(smax, 1e-300), 1.0 / np.maximum(s, 1e-300) ** 2,
                          np.inf)
    with np.errstate(invalid="ignore"):
        cov_rel = np.zeros((p, p))
        for k in range(s.size):
            v = Vt[k]
            if np.isinf(inv_s2[k]):
                cov_rel = cov_rel + np.where(np.outer(v, v) != 0, np.inf, 0.0)
            else:
                cov_rel = cov_rel + inv_s2[k] * np.outer(v, v)
    cov = cov_rel * np.outer(xs, xs)
    combos = []
    for k in range(s.size):
        rel = float(1.0 / s[k]) if s[k] > 0 else math.inf
        v = Vt[k] * np.sign(Vt[k][np.argmax(np.abs(Vt[k]))])
        combos.append({"weights": dict(zip(params, map(float, v))), "rel_uncertainty": rel,
                       "identifiable": bool(rel <= IDENTIFIABLE_REL)})
    return cov, combos, all(c["identifiable"] for c in combos)


def _combo_text(c) -> str:
    terms = " + ".join(f"{w:.2f} d{k}/{k}" for k, w in c["weights"].items() if abs(w) > 0.01)
    return f"{terms} to {100 * c['rel_uncertainty']:.2g} %"


# ----------------------------------------------------------------------------------------------
# the figure
def plot_fit(fr: FitResult, path=None):
    """Each observed series (and profile) against the fitted and the starting model, with the
    normalised residuals ``(model - data) / sigma`` of the fit below it."""
    import matplotlib
    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    obs = fr.observations
    panels = [(s.name, s.t, s.value, s.sigma) for s in obs.series]
    panels += [(f"u at t = {p.t:g} s", p.y, p.u, p.sigma) for p in obs.profiles]
    n = len(panels)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 5.6), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1]}, sharex="col")
    k = 0
    for j, (name, x, v, sg) in enumerate(panels):
        m, m0 = fr.model[k:k + x.size], fr.model_start[k:k + x.size]
        k += x.size
        ax, axr = axes[0, j], axes[1, j]
        unit = QUANTITIES.get(name, "m/s")
        ax.errorbar(x, v, yerr=sg, fmt="o", ms=2.5, lw=0.6, color="0.35", label="data (1σ)",
                    zorder=1)
        ax.plot(x, m0, "--", color="tab:blue", lw=1.2, label="start", zorder=2)
        ax.plot(x, m, "-", color="tab:red", lw=1.6, label="fit", zorder=3)
        pretty = {"m^2/s": "m²/s", "1/s": "s⁻¹"}.get(unit, unit)
        ax.set_ylabel(f"{LONG.get(name, 'velocity u')} [{pretty}]")
        if name not in QUANTITIES:
            ax.set_title(name, fontsize=10)
        axr.axhline(0.0, color="0.5", lw=0.8)
        axr.plot(x, (m - v) / sg, "o", ms=2.5, color="tab:red")
        axr.set_ylabel("(fit − data)/σ")
        axr.set_xlabel("t [s]" if name in QUANTITIES else "depth y [m]")
        if j == 0:
            ax.legend(fontsize=8, frameon=False)
    est = ", ".join(f"{p} = {fr.values[p]:.4g} ± {fr.stderr[p]:.2g}" for p in fr.params)
    fig.suptitle(f"{fr.scene.name}: {est}  (χ²/dof = {fr.reduced_chi2:.3g}"
                 + ("" if fr.identifiable else "; NOT identifiable") + ")", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130)
    return fig
