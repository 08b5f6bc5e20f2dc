"""Plugin registry: formulations and solvers found through entry points.

Two entry-point groups, ``lcp_basal.formulations`` and ``lcp_basal.solvers``. The built-ins register
through the project's own ``pyproject.toml`` exactly as a third party's would, so the core never
imports a plugin by name. Lookups accept a registered name or a class (or instance) directly. A
plugin whose import fails is warned about and skipped; asking for it by name raises
:class:`~lcp_basal.errors.PluginError` with the original error.
"""

from __future__ import annotations

import functools
import warnings
from importlib.metadata import entry_points

from .errors import PluginError, PluginWarning

__all__ = ["FORMULATION_GROUP", "SOLVER_GROUP", "available", "load", "formulation", "solver",
           "clear_cache"]

FORMULATION_GROUP = "lcp_basal.formulations"
SOLVER_GROUP = "lcp_basal.solvers"


def _source(ep) -> str:
    dist = getattr(ep, "dist", None)
    name = getattr(dist, "name", None) or getattr(getattr(dist, "metadata", {}), "get",
                                                  lambda k: None)("Name")
    return f"{ep.value}" + (f" from {name}" if name else "")


@functools.lru_cache(maxsize=None)
def _entry_points(group: str) -> dict:
    """Name -> entry point; on a name clash the first one found wins and a
    :class:`~lcp_basal.errors.PluginWarning` names both sources."""
    eps = {}
    for ep in entry_points(group=group):
        if ep.name in eps:
            if eps[ep.name].value != ep.value:
                warnings.warn(
                    f"two installed plugins register {ep.name!r} in {group!r}: "
                    f"{_source(eps[ep.name])} (used) and {_source(ep)} (ignored); uninstall one, "
                    "or pass the plugin class itself instead of its name", PluginWarning,
                    stacklevel=3)
            continue
        eps[ep.name] = ep
    return eps


@functools.lru_cache(maxsize=None)
def _load(group: str, name: str):
    ep = _entry_points(group)[name]
    try:
        return ep.load()
    except Exception as exc:  # a broken plugin must not take the library down
        raise PluginError(f"the {group} plugin {name!r} ({ep.value}) failed to import: "
                          f"{type(exc).__name__}: {exc}") from exc


def clear_cache() -> None:
    """Forget the cached entry points (after installing a plugin in a running session)."""
    _entry_points.cache_clear()
    _load.cache_clear()


def available(group: str) -> tuple[str, ...]:
    """Names registered in ``group`` (without importing them)."""
    return tuple(sorted(_entry_points(group)))


def load(group: str, spec):
    """The plugin class for ``spec``: a registered name, a class, or an instance."""
    if not isinstance(spec, str):
        return spec
    eps = _entry_points(group)
    if spec not in eps:
        raise PluginError(f"unknown {group.split('.')[-1][:-1]} {spec!r}; registered ones are "
                          f"{sorted(eps)} (a plugin registers under the entry-point group "
                          f"{group!r})")
    return _load(group, spec)


def loadable(group: str) -> dict:
    """Name -> class for every plugin of ``group`` that imports; broken ones are warned about."""
    out = {}
    for name in available(group):
        try:
            out[name] = _load(group, name)
        except PluginError as exc:
            warnings.warn(str(exc), PluginWarning, stacklevel=2)
    return out


def formulation(spec, **options):
    """A formulation instance from a name, class or instance (options go to the class)."""
    obj = load(FORMULATION_GROUP, spec)
    return obj(**options) if isinstance(obj, type) else _with_options(obj, options)


def solver(spec, **options):
    """A solver instance from a name, class or instance (options go to the class)."""
    obj = load(SOLVER_GROUP, spec)
    if isinstance(obj, type):
        return obj(**options) if options else _default_instance(obj)
    return _with_options(obj, options)


def _default_instance(cls):
    """``cls()``, built once per class: solvers are frozen dataclasses of settings (the per-run
    state lives in sessions), so one default instance serves every caller, and a small
    problem's ``solve_lcp`` does not re-validate the defaults on every call (2 us of ~10)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        return cls()
    inst = _DEFAULTS.get(cls)
    if inst is None:
        inst = _DEFAULTS[cls] = cls()
    return inst


#: Default-settings instances of frozen solver classes (immutable values, not state).
_DEFAULTS: dict = {}


def _with_options(obj, options):
    if not options:
        return obj
    from dataclasses import replace
    return replace(obj, **options)


def working_pairs(probe: bool = True, cells: int = 16) -> list:
    """``(formulation, solver, verdict)`` for every installed pair whose classes fit.

    A class fit (the formulation poses a subclass of a class the solver accepts) is necessary
    but not sufficient: a solver may still refuse an instance (``enumeration`` enumerates only
    small problems) or fail it. With ``probe=True`` each pair runs one step of a probe scene
    (the built-in ``columbia-decelerating``, a flowing start, ``cells`` cells) through
    :func:`lcp_basal.simulate`, and the verdict is ``"ok"`` only when that step passes the
    core's verdict; otherwise it says why. With ``probe=False`` every class fit is ``"ok"``. A
    formulation that poses nothing is listed with the solver ``None``.

    This is discovery, for users; the project's own tests and benchmark take their pairs from
    :mod:`lcp_basal.capabilities`.
    """
    from .errors import LcpBasalError
    from .scene import builtin_scene
    from .simulate import simulate
    forms = loadable(FORMULATION_GROUP)
    solvers = loadable(SOLVER_GROUP)
    scene = builtin_scene("columbia-decelerating") if probe else None
    out = []
    for fname, fcls in forms.items():
        if not fcls.poses:
            candidates = [None]
        else:
            candidates = [s for s, scls in solvers.items()
                          if any(issubclass(p, a) for p in fcls.poses for a in scls.accepts)]
        for sname in candidates:
            verdict = "ok"
            if probe:
                try:
                    res = simulate(scene, fname, sname, t_end=0.005, dt=0.005, cells=cells,
                                   save_times=[], progress=False, throw=False)
                    if not res.success:
                        verdict = f"fails the probe step: {res.message}"
                except LcpBasalError as exc:
                    verdict = f"refused: {exc}"
            out.append((fname, sname, verdict))
    return out
