"""The ``lcp-basal`` command.

::

    lcp-basal run [SCENE-NAME | scene.toml] [--formulation F] [--solver S] [--cells N]
                  [--dt DT] [--t-end T] [--rtol R [--atol A]] [--max-steps N]
                  [--out DIR] [--force]
    lcp-basal sweep SCENE --param KEY=V1,V2,... [--param ...] [--grid | --zip] --out DIR
                    [--workers N] [--scheduler ADDRESS] [--plot] [run options]
    lcp-basal fit SCENE DATA.csv --param KEY [--param ...] [--bounds KEY=LO,HI] [--start KEY=V]
                  [--profiles P.csv] [--operator experiment|exact] --out DIR [--workers N]
    lcp-basal scenes
    lcp-basal list
    lcp-basal figures [--out DIR] [--quick]
    lcp-basal bench [--quick] [--out DIR] [--workers N]

``run`` without a scene runs the default scene, ``parez-brittle-start``. It streams the run
into ``DIR/result.nc`` as it goes (written in ``DIR.tmp-<pid>-<random>`` and renamed into place
at the end; :mod:`lcp_basal.output`), then writes ``timeseries.csv``, ``summary.json`` and the
plots. An earlier result in ``DIR`` is kept unless ``--force``; a failed or interrupted run never
replaces one (it goes to ``DIR.partial-<stamp>``).

Exit status: 0 for a complete run; 2 for an error a user can fix (a bad scene, an unknown plugin,
an incompatible pair, an unusable ``--out``: all refused before the first step) or a failed step,
with the message and no traceback; 130 / 143 after SIGINT / SIGTERM, which stop the run at the
end of the current step and keep what was computed (one line on stderr says where).
"""

from __future__ import annotations

import argparse
import signal
import sys

from . import registry
from .errors import Interrupted, LcpBasalError, PluginError

DEFAULT_SCENE = "parez-brittle-start"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lcp-basal",
        description="Granular surface flows over fragile and brittle erodible beds "
                    "(Capart 2023) as time-stepped complementarity problems.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate a scene and write timeseries.csv, summary.json "
                                   "and PNG plots")
    r.add_argument("scene", nargs="?", default=DEFAULT_SCENE,
                   help=f"built-in scene name or TOML file (default: {DEFAULT_SCENE})")
    r.add_argument("--formulation", default="moving_grid", help="formulation plugin name")
    r.add_argument("--solver", default=None,
                   help="solver plugin name (default: the formulation's default solver; a "
                        "formulation that integrates its own steps, regularized, takes none)")
    r.add_argument("--cells", type=int, default=None, help="cells across the layer")
    r.add_argument("--dt", type=float, default=None,
                   help="time step [s] (with --rtol: the largest step)")
    r.add_argument("--rtol", type=float, default=None,
                   help="adaptive steps under this relative error tolerance (step doubling "
                        "with extrapolation, located mode switches), e.g. 1e-4")
    r.add_argument("--atol", type=float, default=None,
                   help="absolute tolerance of the adaptive steps, relative to the scene's "
                        "thickness and velocity scales (default: rtol)")
    r.add_argument("--t-end", type=float, default=None, help="duration [s]")
    r.add_argument("--max-steps", type=int, default=None,
                   help="largest number of steps the run may take (a longer run is refused "
                        "before the first step)")
    r.add_argument("--out", default="lcp-basal-out", help="output directory "
                                                           "(default: ./lcp-basal-out)")
    r.add_argument("--force", action="store_true",
                   help="replace an earlier result in --out (without it, it is kept and the "
                        "run refused)")
    r.add_argument("--no-progress", action="store_true", help="never show a progress bar")
    r.add_argument("--solver-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the solver (a field of its settings dataclass), typed "
                        "from that field; repeatable (e.g. --solver-option tol=1e-8)")
    r.add_argument("--formulation-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the formulation, likewise; repeatable")
    _sweep_parser(sub)
    _fit_parser(sub)
    sub.add_parser("scenes", help="list the built-in scenes")
    sub.add_parser("list", help="list formulations, solvers and the pairs that work")
    f = sub.add_parser("figures", help="reproduce the model panels of Capart (2023): figures 2, "
                                       "3(d-f), 4 and the section 4 hysteresis loop, as PNGs "
                                       "with key-number tables (CSV, Markdown)")
    f.add_argument("--out", default="lcp-basal-figures",
                   help="output directory (default: ./lcp-basal-figures)")
    f.add_argument("--quick", action="store_true",
                   help="coarse steps and grids (seconds instead of a minute; for CI)")
    b = sub.add_parser("bench", help="work-precision benchmark of every formulation x solver "
                                     "pair: diagrams, cost ratios to a gtsv solve, performance "
                                     "profiles, scaling (CSV, Markdown, PNG)")
    b.add_argument("--quick", action="store_true",
                   help="short cases, tight time budgets (about a minute; for CI)")
    b.add_argument("--out", default="lcp-basal-bench",
                   help="output directory (default: ./lcp-basal-bench)")
    b.add_argument("--workers", type=int, default=None,
                   help="worker processes for the benchmark's independent units, each "
                        "measured inside its own process (default: the CPUs available; "
                        "1: everything in this process)")
    return p


def _sweep_parser(sub) -> None:
    s = sub.add_parser("sweep", help="run a scene over a grid (or zip) of parameter values into "
                                     "one labelled dataset, DIR/sweep.nc; resumable")
    s.add_argument("scene", help="built-in scene name or TOML file")
    s.add_argument("--param", action="append", required=True, metavar="KEY=V1,V2,...",
                   help="a scene TOML path and its values, or KEY=START:STOP:NUM (evenly "
                        "spaced); repeatable, e.g. --param protocol.theta_deg=36,38,40")
    m = s.add_mutually_exclusive_group()
    m.add_argument("--grid", dest="mode", action="store_const", const="grid",
                   help="every combination of the values (default)")
    m.add_argument("--zip", dest="mode", action="store_const", const="zip",
                   help="the k-th values of every --param together")
    s.set_defaults(mode="grid")
    s.add_argument("--out", required=True, help="the sweep's directory (finished members are "
                                                "kept there and skipped by a rerun)")
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: the CPUs available)")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the members on this Dask scheduler (tcp://host:8786)")
    s.add_argument("--engine", choices=("processes", "dask", "serial"), default=None,
                   help="processes (default), dask (a LocalCluster unless --scheduler), serial")
    s.add_argument("--plot", action="store_true",
                   help="also draw DIR/regime_map.png (final h and mode over two parameters)")
    s.add_argument("--force", action="store_true",
                   help="let this sweep take over a DIR that holds another one (members "
                        "already computed are reused)")
    s.add_argument("--formulation", default="moving_grid", help="formulation plugin name")
    s.add_argument("--solver", default=None, help="solver plugin name")
    s.add_argument("--cells", type=int, default=None, help="cells across the layer")
    s.add_argument("--dt", type=float, default=None, help="time step [s]")
    s.add_argument("--t-end", type=float, default=None, help="duration [s]")
    s.add_argument("--rtol", type=float, default=None, help="adaptive steps (see run)")
    s.add_argument("--atol", type=float, default=None, help="absolute tolerance (see run)")
    s.add_argument("--max-steps", type=int, default=None, help="largest steps per member")
    s.add_argument("--no-progress", action="store_true", help="never show a progress bar")
    s.add_argument("--solver-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the solver; repeatable")
    s.add_argument("--formulation-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the formulation; repeatable")


def _sweep(args) -> int:
    from pathlib import Path

    from .errors import SettingError
    from .sweep import parse_param, sweep
    params = {}
    for text in args.param:
        key, values = parse_param(text)
        if key in params:
            raise SettingError(f"--param {key} is given twice; give all its values in one "
                               f"--param {key}=V1,V2,...")
        params[key] = values
    fopts = plugin_options(registry.FORMULATION_GROUP, args.formulation,
                           args.formulation_option, "--formulation-option")
    sopts = {}
    if args.solver_option:
        spec = args.solver or registry.load(registry.FORMULATION_GROUP,
                                            args.formulation).default_solver
        sopts = plugin_options(registry.SOLVER_GROUP, spec, args.solver_option,
                               "--solver-option")
    settings = {k: v for k, v in (("cells", args.cells), ("dt", args.dt),
                                  ("t_end", args.t_end), ("rtol", args.rtol),
                                  ("atol", args.atol), ("max_steps", args.max_steps),
                                  ("formulation_options", fopts or None),
                                  ("solver_options", sopts or None)) if v is not None}
    journal = Path(args.out) / "journal.log"
    before = len(journal.read_text().splitlines()) if journal.is_file() else 0
    ds = sweep(args.scene, params, args.formulation, args.solver, mode=args.mode,
               engine=args.engine, workers=args.workers, scheduler=args.scheduler,
               out=args.out, force=args.force, handle_signals=True,
               progress=False if args.no_progress else None, **settings)
    after = len(journal.read_text().splitlines()) if journal.is_file() else 0
    counts = {}
    for s in ds.status.values.ravel():
        counts[str(s)] = counts.get(str(s), 0) + 1
    shape = " x ".join(f"{ds.sizes[d]} {d}" for d in ds.status.dims)
    print(f"{ds.attrs['scene']}: {ds.status.size} members ({shape}) with "
          f"{ds.attrs['formulation']}/{ds.attrs['solver']}: "
          + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
          + f"; {after - before} computed now, the others already in {args.out}")
    bad = [(s, m) for s, m in zip(ds.status.values.ravel(), ds.message.values.ravel())
           if s != "complete"]
    if bad:
        print(f"  first {bad[0][0]} member: {bad[0][1]}")
    print(f"  dataset           {Path(args.out) / 'sweep.nc'}")
    if args.plot:
        from .regime_map import plot_regime_map
        print(f"  regime map        {plot_regime_map(ds, Path(args.out) / 'regime_map.png')}")
    return 0


def _fit_parser(sub) -> None:
    f = sub.add_parser("fit", help="fit scene parameters (e.g. grains.chi, bed.tan_phi_e) to "
                                   "measured h(t), u(t) and profiles by weighted least squares")
    f.add_argument("scene", help="built-in scene name or TOML file (its other values are kept)")
    f.add_argument("data", help="observations: CSV ('t [s],h [m],h_sigma [m],...', see "
                                "lcp_basal.fit) or netCDF")
    f.add_argument("--param", action="append", required=True, metavar="KEY",
                   help="a scene TOML path to fit; repeatable, e.g. --param grains.chi")
    f.add_argument("--bounds", action="append", default=[], metavar="KEY=LO,HI",
                   help="bounds of a fitted parameter (default: a factor 4 around the start, "
                        "within what the scene accepts)")
    f.add_argument("--start", action="append", default=[], metavar="KEY=VALUE",
                   help="starting value (default: the scene's)")
    f.add_argument("--profiles", default=None, help="velocity profiles u(y): CSV "
                                                     "'t [s],y [m],u [m/s],u_sigma [m/s]'")
    f.add_argument("--operator", choices=("experiment", "exact"), default="experiment",
                   help="observe the model as the experiments do (2 %% thickness, top-decile "
                        "shear rate on 2 mm bins; default) or by its exact quantities")
    f.add_argument("--out", required=True, help="directory for fit.json, fitted.toml, fit.png")
    f.add_argument("--force", action="store_true", help="replace the files of an earlier fit")
    f.add_argument("--workers", type=int, default=None, help="worker processes for the "
                                                             "finite differences")
    f.add_argument("--engine", choices=("processes", "dask", "serial"), default=None,
                   help="where the runs go (default serial: in this process; processes "
                        "or dask pay off when one run takes seconds)")
    f.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a Dask scheduler")
    f.add_argument("--formulation", default="moving_grid", help="formulation plugin name")
    f.add_argument("--solver", default=None, help="solver plugin name")
    f.add_argument("--cells", type=int, default=None, help="cells across the layer")
    f.add_argument("--dt", type=float, default=None, help="time step [s]")
    f.add_argument("--t-end", type=float, default=None, help="duration [s] (default: the "
                                                             "last observation time)")
    f.add_argument("--max-nfev", type=int, default=60, help="largest number of evaluations")


def _key_values(items, flag, pair=False):
    from .errors import SettingError
    out = {}
    for text in items:
        key, sep, raw = text.partition("=")
        try:
            vals = [float(v) for v in raw.split(",")] if sep else []
        except ValueError:
            vals = []
        if not key.strip() or len(vals) != (2 if pair else 1):
            raise SettingError(f"{flag} {text!r} must be KEY=" + ("LO,HI" if pair else "VALUE")
                               + f" with numbers, e.g. {flag} grains.chi="
                               + ("0.1,1.0" if pair else "0.4"))
        out[key.strip()] = tuple(vals) if pair else vals[0]
    return out


def _fit(args) -> int:
    from .fit import fit, read_observations
    obs = read_observations(args.data, profiles=args.profiles)
    fr = fit(args.scene, obs, args.param, start=_key_values(args.start, "--start") or None,
             bounds=_key_values(args.bounds, "--bounds", pair=True) or None,
             formulation=args.formulation, solver=args.solver, operator=args.operator,
             t_end=args.t_end, dt=args.dt, cells=args.cells, max_nfev=args.max_nfev,
             engine=args.engine, workers=args.workers, scheduler=args.scheduler)
    paths = fr.write(args.out, force=args.force)
    print(f"{fr.scene.name}: fitted {len(fr.params)} parameter(s) to {obs.size} values in "
          f"{fr.simulations} runs ({fr.wall_time:.1f} s), chi2/dof = {fr.reduced_chi2:.3g}"
          + ("" if fr.identifiable else "  -- NOT IDENTIFIABLE, see fit.json"))
    for k in fr.params:
        print(f"  {k:24s} {fr.values[k]:.6g} +- {fr.stderr[k]:.2g}   (start {fr.start[k]:.6g})")
    for name, path in paths.items():
        print(f"  {name:24s} {path}")
    return 0


def plugin_options(group: str, name: str, items, flag: str) -> dict:
    """``KEY=VALUE`` strings as the settings of the plugin ``name`` of ``group``, each value
    typed from the field's default (bool, int, float, str) or read as a Python literal (tuples,
    dicts, None). An unknown key or a bad value raises
    :class:`~lcp_basal.errors.PluginError` / :class:`~lcp_basal.errors.SettingError` listing
    the valid keys."""
    import ast
    import dataclasses
    from .errors import SettingError
    cls = registry.load(group, name)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    valid = ", ".join(sorted(fields))
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SettingError(f"{flag} {item!r} must be KEY=VALUE; the keys of {name!r} are: "
                               f"{valid}")
        if key not in fields:
            raise PluginError(f"{flag}: {name!r} has no setting {key!r}; its settings are: "
                              f"{valid}")
        f = fields[key]
        default = f.default if f.default is not dataclasses.MISSING else None
        try:
            if isinstance(default, bool):
                low = raw.strip().lower()
                if low not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                    raise ValueError("not a boolean")
                value = low in ("true", "1", "yes", "on")
            elif isinstance(default, int):
                value = int(raw)
            elif isinstance(default, float):
                value = float(raw)
            elif isinstance(default, str):
                value = raw
            else:
                try:
                    value = ast.literal_eval(raw)
                except (ValueError, SyntaxError):
                    value = raw   # a name (e.g. inner=osqp)
        except ValueError:
            kind = type(default).__name__
            raise SettingError(f"{flag} {key}={raw!r}: {name!r} expects a {kind} for {key} "
                               f"(default {default!r}); its settings are: {valid}") from None
        out[key] = value
    return out


def _run(args) -> int:
    from .simulate import simulate
    from .scene import get_scene
    scene = get_scene(args.scene)
    fopts = plugin_options(registry.FORMULATION_GROUP, args.formulation,
                           args.formulation_option, "--formulation-option")
    sopts = {}
    if args.solver_option:
        spec = args.solver
        if spec is None:   # the formulation's default solver
            spec = registry.load(registry.FORMULATION_GROUP, args.formulation).default_solver
        if spec is None:
            raise PluginError(f"formulation {args.formulation!r} runs without a solver, so "
                              "--solver-option has nothing to set")
        sopts = plugin_options(registry.SOLVER_GROUP, spec, args.solver_option,
                               "--solver-option")
    # the run streams to --out and never holds its steps in memory; the signals are ours
    # only here, where the command owns the process
    result = simulate(scene, formulation=args.formulation, solver=args.solver, cells=args.cells,
                      dt=args.dt, t_end=args.t_end, max_steps=args.max_steps,
                      rtol=args.rtol, atol=args.atol,
                      formulation_options=fopts or None, solver_options=sopts or None,
                      progress=False if args.no_progress else None, out=args.out,
                      force=args.force, handle_signals=True)
    paths = {p.stem if p.suffix != ".nc" else "netcdf": p
             for p in sorted(result.path.iterdir())}
    s = result.summary()
    print(f"{scene.name}: {s['steps']} steps with {result.formulation}/{result.solver}, "
          f"t_end = {s['t_end']:g} s, final h = {s['final']['h']:.6g} m, surface velocity = "
          f"{s['final']['surface_velocity']:.6g} m/s, max residual = {s['max_residual']:.2e}")
    for ev in result.events:
        if ev.kind != "inclination":
            pm = f" +- {ev.uncertainty:.2g}" if ev.uncertainty else ""
            print(f"  event t = {ev.t:.10g}{pm} s: {ev.kind} {ev.before} -> {ev.after}")
    for name, path in paths.items():
        print(f"  {name:17s} {path}")
    return 0


def _scenes() -> int:
    from .scene import builtin_scene, builtin_scene_names
    for name in builtin_scene_names():
        s = builtin_scene(name)
        print(f"{name}\n    {s.description}\n    [{s.reference}]")
    return 0


def _list() -> int:
    forms = registry.loadable(registry.FORMULATION_GROUP)
    solvers = registry.loadable(registry.SOLVER_GROUP)
    print("formulations:")
    for name, cls in forms.items():
        print(f"  {name:22s} poses {', '.join(c.__name__ for c in cls.poses)}")
    print("solvers:")
    for name, cls in solvers.items():
        print(f"  {name:22s} accepts {', '.join(c.__name__ for c in cls.accepts)}")
    print("pairs (formulation / solver), probed on one step of columbia-decelerating and "
          "judged by the core's verdict:")
    for fname, sname, verdict in registry.working_pairs():
        label = "(no solver: integrates its own steps)" if sname is None else sname
        print(f"  {fname} / {label}" + ("" if verdict == "ok" else f"   -- {verdict}"))
    return 0


def _figures(args) -> int:
    from .figures import FIGURES, make
    for name in FIGURES:
        out = make(name, args.out, quick=args.quick)
        print(f"{name}: {out.png}  (tables: {out.csv.name}, {out.md.name})")
        print(out.table.to_markdown())
    return 0


def _bench(args) -> int:
    from .bench import run
    summary = run(args.out, quick=args.quick, progress=print, workers=args.workers)
    print(f"bench ({'quick' if args.quick else 'full'}) done in {summary['elapsed_s']:.0f} s; "
          f"report: {args.out}/report.md")
    for t in summary["targets"]:
        print(f"  {'met   ' if t['met'] else 'missed'} {t['target']}: {t['pair']} "
              f"{t['value']:.3g}")
    return 0


def main(argv=None) -> int:
    """Entry point of the ``lcp-basal`` command; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "sweep":
            return _sweep(args)
        if args.command == "fit":
            return _fit(args)
        if args.command == "scenes":
            return _scenes()
        if args.command == "figures":
            return _figures(args)
        if args.command == "bench":
            return _bench(args)
        return _list()
    except Interrupted as exc:
        # one line: the message says when and where the partial result went
        print(f"lcp-basal: {exc}", file=sys.stderr)
        return 128 + int(exc.signal or signal.SIGINT)
    except LcpBasalError as exc:
        print(f"lcp-basal: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # stdout closed early (lcp-basal list | head): the work is done, say nothing more
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt as exc:
        # a signal before the run's handlers were installed, or a second one during a step
        notes = "; ".join(getattr(exc, "__notes__", ()))
        print("lcp-basal: interrupted" + (f"; {notes}" if notes else ""), file=sys.stderr)
        return 128 + signal.SIGINT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
