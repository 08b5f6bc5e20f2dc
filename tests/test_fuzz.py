"""Fuzzing: mutated scene files and CLI arguments never end in a traceback.

Scene files start from the built-in scenes (``lcp_basal/scenes/*.toml``, with a tiny ``[run]``
table so that a run that is accepted is quick) and are mutated by hypothesis: values replaced by
tiny, huge, negative, zero, NaN, inf, strings, lists, tables or deep nests, or scaled by 10^k;
keys deleted or added (up to 50 000 unknown ones); protocol schedules, initial states, walls,
floors and beds redrawn; the bytes of the file broken (non-UTF-8 bytes, NUL, truncation, a
byte-order mark, brackets nested thousands deep, dotted keys hundreds deep). CLI arguments
combine built-in scenes with fuzzed ``--dt``, ``--t-end``, ``--cells``, ``--formulation``,
``--solver`` and ``--max-steps``.

Every case asserts: the outcome is a result or a typed :class:`~lcp_basal.errors.LcpBasalError`
(CLI: exit status 0 or 2, argparse's own exit included), never another exception; no NaN or
inf in any output (the result's series and saved profiles, ``timeseries.csv``,
``summary.json``); never ``h < 0`` nor ``u < 0``.

The default run draws a small derandomised subset (well under a minute); ``-m stress`` runs
``tests/stress/test_fuzz.py``, over a thousand cases with the same strategies.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import json
import math
import signal
import tomllib
from decimal import Decimal
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lcp_basal
from lcp_basal import cli
from lcp_basal.errors import ConvergenceError, LcpBasalError

# ----------------------------------------------------------------------------------------------
# the seeds: built-in scenes with a tiny run


#: The run table every seed scene gets: 4 steps on 8 cells, one saved profile.
TINY_RUN = {"t_end": 0.02, "dt": 0.005, "cells": 8, "save_times": [0.01]}

#: Steps a fuzzed run may take (``max_steps``, ``--max-steps``).
MAX_STEPS = 60


def _seed(name: str) -> dict:
    text = (resources.files("lcp_basal") / "scenes" / f"{name}.toml").read_text("utf-8")
    data = tomllib.loads(text)
    data["run"] = dict(TINY_RUN)
    return data


SEED_NAMES = lcp_basal.builtin_scene_names()
SEEDS = {name: _seed(name) for name in SEED_NAMES}


def _cli_has_max_steps() -> bool:
    with contextlib.redirect_stderr(io.StringIO()):
        try:
            cli._parser().parse_args(["run", "--max-steps", "1"])
        except SystemExit:
            return False
    return True


#: The CLI flag is added in parallel with these tests; without it runs are kept short by
#: --t-end and --dt instead.
HAS_MAX_STEPS = _cli_has_max_steps()


# ----------------------------------------------------------------------------------------------
# a TOML writer that can write anything the mutations make (keys always quoted)


class Raw(str):
    """Text written into the TOML file as is (dates, broken syntax)."""


def _value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r}")


def _string(v: str) -> str:
    # raw UTF-8 (TOML has no surrogate-pair escapes), control characters escaped
    return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")


def _key(k) -> str:
    return _string(str(k))


def to_toml(data: dict) -> str:
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{_key(k)}]")
            lines.extend(f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# values and mutations

SPECIAL_FLOATS = [0.0, -0.0, -1.0, 5e-324, 1e-320, 2.2250738585072014e-308, 1e-300, 1e-200,
                  1e-160, 1.5e-154, 1e-103, 1e-100, 1e-30, 1e-12, 1e-6, 0.5, 1.0, 89.99999,
                  90.0, 1e6, 1e12, 9.2e18, 1e30, 1e100, 1e103, 1e154, 1e160, 1e200, 1e300,
                  1.7976931348623157e308, math.nan, math.inf, -math.inf, -1e300, -1e-300]

NESTS = [[[[[]]]], {"a": {"b": {"c": {"d": 1}}}}, [{"t": [{"x": [1]}]}]]

weird_values = st.one_of(
    st.sampled_from(SPECIAL_FLOATS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-2 ** 70, 2 ** 70),
    st.sampled_from([0, 1, 3, 4, -5, 2 ** 63, 10 ** 400, -10 ** 400, True, False]),
    st.sampled_from(["0.1", "", "x" * 2000, "brittle", "fragile", "steady", "profile", "rest",
                     "\u00b0\u00e9\u2603"]),
    st.text(max_size=12),
    st.sampled_from([[], [1.0, 2.0], [0.0, "a"], {}, {"value": 0.2}, [1.0] * 5000]),
    st.sampled_from(NESTS),
    st.sampled_from([Raw("1979-05-27"), Raw("07:32:00"), Raw("1979-05-27T07:32:00Z")]),
).map(copy.deepcopy)  # a fresh object each time: later mutations must not reach the pools


def _paths(node, prefix=()):
    """Every path (tuple of keys / indices) to a value in the document, tables included."""
    out = []
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list) and len(node) <= 64:
        items = enumerate(node)
    else:
        return out
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(_paths(v, prefix + (k,)))
    return out


def _parent(data, path):
    node = data
    for k in path[:-1]:
        node = node[k]
    return node


def _scaled(x, k):
    """``x 10^k`` as a float (0 or inf where it leaves the float range)."""
    if isinstance(x, float) and not math.isfinite(x):
        return x
    return float(Decimal(x if isinstance(x, int) else repr(x)) * Decimal(10) ** k)


def _tan_deg(x):
    return math.degrees(math.atan(x))


@st.composite
def mutate(draw, data):
    kind = draw(st.sampled_from(["set", "set", "scale", "scale", "nudge", "nudge", "delete",
                                 "unknown", "schedule", "initial", "walls", "floor", "bed",
                                 "run", "g"]))
    paths = _paths(data)
    if kind == "set" and paths:
        path = draw(st.sampled_from(paths))
        _parent(data, path)[path[-1]] = draw(weird_values)
    elif kind == "scale":
        nums = [p for p in paths if isinstance(_parent(data, p)[p[-1]], (int, float))
                and not isinstance(_parent(data, p)[p[-1]], bool)]
        if nums:
            path = draw(st.sampled_from(nums))
            k = draw(st.one_of(st.integers(-330, 330), st.sampled_from([-160, -103, 103, 160])))
            _parent(data, path)[path[-1]] = _scaled(_parent(data, path)[path[-1]], k)
    elif kind == "nudge":
        # a plausible but odd value (within three decades), so that many runs take steps
        nums = [p for p in paths if isinstance(_parent(data, p)[p[-1]], float)
                and p[0] != "run"]
        if nums:
            path = draw(st.sampled_from(nums))
            x = _parent(data, path)[path[-1]]
            _parent(data, path)[path[-1]] = x * 10.0 ** draw(st.floats(-3.0, 3.0))
    elif kind == "delete" and paths:
        path = draw(st.sampled_from(paths))
        del _parent(data, path)[path[-1]]
    elif kind == "unknown":
        tables = [()] + [p for p in paths if isinstance(_parent(data, p)[p[-1]], dict)]
        path = draw(st.sampled_from(tables))
        node = data if path == () else _parent(data, path)[path[-1]]
        n = draw(st.sampled_from([1, 2, 7, 50_000]))
        if n > 10:
            node.update({f"key{i}": i for i in range(n)})
        else:
            for _ in range(n):
                node[draw(st.text(min_size=1, max_size=8))] = draw(weird_values)
    elif kind == "schedule":
        n = draw(st.integers(0, 5))
        pts, t = [], 0.0
        for i in range(n):
            pt = {"t": t if i == 0 else draw(st.one_of(st.floats(0, 0.05),
                                                         st.sampled_from(SPECIAL_FLOATS))),
                  "theta_deg": draw(st.one_of(st.floats(0, 89.9), st.sampled_from(SPECIAL_FLOATS)))}
            if draw(st.booleans()):
                pt["ramp"] = draw(st.one_of(st.floats(0, 0.02), st.sampled_from(SPECIAL_FLOATS)))
            pts.append(pt)
        data["protocol"] = {"schedule": pts}
    elif kind == "initial":
        state = draw(st.sampled_from(["rest", "steady", "profile", "moving"]))
        if state == "steady":
            ini = {"state": "steady", "theta_deg": draw(st.one_of(
                st.floats(0, 89.9), st.sampled_from(SPECIAL_FLOATS)))}
            if draw(st.booleans()):
                ini["h"] = draw(st.one_of(st.floats(1e-4, 10.0), st.sampled_from(SPECIAL_FLOATS)))
        elif state == "profile":
            n = draw(st.integers(2, 12))
            hk = draw(st.integers(-320, 320))
            uk = draw(st.integers(-320, 320))
            y = [_scaled(i / (n - 1), hk) for i in range(n)]
            u = [_scaled(1.0 - (i / (n - 1)) ** 1.5, uk) for i in range(n)]
            if draw(st.booleans()):
                i = draw(st.integers(0, n - 1))
                (y if draw(st.booleans()) else u)[i] = draw(weird_values)
            ini = {"state": "profile", "y": y, "u": u}
        else:
            ini = {"state": state}
        data["initial"] = ini
    elif kind == "walls":
        if draw(st.booleans()):
            data.pop("walls", None)
        else:
            data["walls"] = {"W": draw(st.one_of(st.floats(1e-4, 1e3), weird_values)),
                             "mu_w": draw(st.one_of(st.floats(0.0, 1.0), weird_values))}
    elif kind == "floor":
        if draw(st.booleans()):
            data.pop("floor", None)
        else:
            data["floor"] = {"H": draw(st.one_of(st.floats(1e-4, 20.0), weird_values))}
    elif kind == "bed":
        if draw(st.booleans()):
            data["bed"] = {"kind": "fragile"}
        else:
            grains = data.get("grains")
            tc = grains.get("tan_phi_c", 0.3) if isinstance(grains, dict) else 0.3
            tc = tc if isinstance(tc, float) and math.isfinite(tc) else 0.3
            gap = 10.0 ** -draw(st.integers(0, 320))
            data["bed"] = {"kind": "brittle", "tan_phi_e": tc + gap}
            if draw(st.booleans()):
                data["bed"]["tan_phi_p"] = draw(st.one_of(st.floats(0, 5), weird_values))
    elif kind == "run":
        run = data["run"] if isinstance(data.get("run"), dict) else {}
        key = draw(st.sampled_from(["t_end", "dt", "cells", "save_times"]))
        run[key] = draw(st.one_of(weird_values, st.sampled_from(
            [0.005, 0.02, 1e-6, 1e-12, 3, 4, 5, 1_000_001, [0.0, 0.01, 0.02], [1e-300]])))
        data["run"] = run
    elif kind == "g":
        data["g"] = draw(weird_values)
    return data


@st.composite
def broken_bytes(draw, raw: bytes):
    kind = draw(st.sampled_from(["invalid-utf8", "nul", "truncate", "bom", "brackets",
                                 "inline-tables", "dotted", "bytes", "header"]))
    at = draw(st.integers(0, len(raw)))
    if kind == "invalid-utf8":
        return raw[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\x80", b"\xed\xa0\x80",
                                                 b"\xfe\xff"])) + raw[at:]
    if kind == "nul":
        return raw[:at] + b"\x00" + raw[at:]
    if kind == "truncate":
        return raw[:at]
    if kind == "bom":
        return b"\xef\xbb\xbf" + raw
    d = draw(st.sampled_from([4, 5, 40, 400, 5000, 100_000]))
    if kind == "brackets":
        return raw + b"\nzz = " + b"[" * d + b"]" * d + b"\n"
    if kind == "inline-tables":
        return raw + b"\nzz = " + b"{a = " * d + b"1" + b"}" * d + b"\n"
    if kind == "dotted":
        return raw + b"\n" + b".".join([b"a"] * min(d, 400)) + b" = 1\n"
    if kind == "header":
        return raw + b"\n[" + b".".join([b"b"] * min(d, 400)) + b"]\nx = 1\n"
    return raw[:at] + draw(st.binary(min_size=1, max_size=24)) + raw[at:]


@st.composite
def scene_files(draw):
    """The bytes of a mutated scene file."""
    data = copy.deepcopy(SEEDS[draw(st.sampled_from(SEED_NAMES))])
    for _ in range(draw(st.integers(0, 4))):
        data = draw(mutate(data))
    raw = to_toml(data).encode("utf-8", "surrogatepass")
    if draw(st.integers(0, 5)) == 0:
        raw = draw(broken_bytes(raw))
    return raw


FORMULATIONS = ["moving_grid", "moving_grid_linear", "fixed_grid", "regularized"]
SOLVERS = ["enumeration", "lemke", "casadi_newton", "osqp", "cvxpy"]

DT = ["5e-324", "1e-300", "1e-10", "1e-4", "0.001", "0.005", "0.01", "0.05", "1", "1e10", "0",
      "-0.01", "nan", "inf", "-inf", "abc", ""]
T_END = ["1e-12", "0.001", "0.01", "0.02", "0.05", "0.1", "12", "1e10", "0", "-1", "nan", "inf",
         "1e300"]
CELLS = ["-5", "0", "3", "4", "5", "8", "16", "64", "1000001", "1" + "0" * 30, "abc", "8.5"]
MAX = ["1", "2", "60", "0", "-1", "abc", "1" + "0" * 30]
#: Values that make a run that is accepted and quick (drawn twice as often as the pools above,
#: so that a good share of the cases runs steps instead of being refused).
QUICK = {"--dt": ["0.001", "0.005", "0.01"], "--t-end": ["0.005", "0.01", "0.02", "0.03"],
         "--cells": ["4", "8", "16"]}


@st.composite
def cli_arguments(draw, scene_path=None):
    """``lcp-basal run`` arguments (without --out)."""
    scene = scene_path or draw(st.sampled_from(list(SEED_NAMES) * 3 + ["no-such-scene",
                                                                        "missing.toml"]))
    argv = ["run", scene, "--no-progress"]
    opts = {}
    for flag, pool in (("--dt", DT), ("--t-end", T_END), ("--cells", CELLS)):
        how = draw(st.integers(0, 5))
        if how == 0:
            continue  # the scene's own value
        opts[flag] = draw(st.sampled_from(pool if how == 1 else QUICK[flag]))
    if draw(st.integers(0, 2)) == 0:
        opts["--formulation"] = draw(st.sampled_from(FORMULATIONS + ["nope"]))
    if draw(st.integers(0, 2)) == 0:
        opts["--solver"] = draw(st.sampled_from(SOLVERS + ["nope"]))
    if HAS_MAX_STEPS:
        opts["--max-steps"] = draw(st.sampled_from(MAX)) if draw(st.integers(0, 5)) == 0 \
            else str(MAX_STEPS)
    else:
        _keep_short(opts)
    for flag, value in opts.items():
        argv += [flag, value] if not value.startswith("-") else [f"{flag}={value}"]
    return argv


def _number(text):
    try:
        return float(text)
    except ValueError:
        return None


def _keep_short(opts):
    """Without --max-steps: bound the run by --t-end and --dt (at most MAX_STEPS steps), and a
    grid of at most 64 cells."""
    dt = _number(opts.get("--dt", "0.005"))
    t_end = _number(opts.get("--t-end", "0.02"))
    if dt is not None and t_end is not None and dt > 0 and t_end > 0 and \
            math.isfinite(dt) and math.isfinite(t_end) and t_end / dt > MAX_STEPS:
        opts["--t-end"] = repr(dt * MAX_STEPS / 2)
    if "--t-end" not in opts:
        opts["--t-end"] = "0.02"
    if "--dt" not in opts:
        opts["--dt"] = "0.005"
    if "--cells" not in opts:
        opts["--cells"] = "8"


# ----------------------------------------------------------------------------------------------
# the checks


@contextlib.contextmanager
def time_limit(seconds: float, what: str):
    """Fail a case that hangs (a run the checks should have refused, or a solver that spins)."""
    def alarm(signum, frame):
        raise AssertionError(f"{what} took more than {seconds} s")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


PHYSICAL = ("h", "surface_velocity", "discharge", "basal_shear_rate", "max_shear_rate", "e", "d")
NONNEGATIVE = ("h", "surface_velocity", "discharge", "e", "d")


#: A velocity counts as negative below ``-ROUNDOFF U``, with ``U`` the run's velocity scale
#: (the largest of its velocities and of the steps' driving ``g |tan theta - tan phi| dt``):
#: each step is solved to the verdict's tolerance relative to that scale, so ``-1e-21`` m/s in a
#: flow of 1 m/s, or ``-1e-150`` m/s where a step's driving is 0.01 m/s, is round-off, not
#: reverse flow. Thicknesses and rates must be >= 0 exactly.
ROUNDOFF = 1e-9


def _velocity_scale(res) -> float:
    scene = res.scene
    tt = [math.tan(math.radians(th)) for th in scene.protocol.theta_deg_range()]
    drive = scene.g * max(max(abs(t - scene.tan_phi_c) for t in tt),
                          scene.tan_phi_e - scene.tan_phi_c)
    dt = float(np.max(np.diff(np.asarray(res.t, dtype=float)), initial=0.0))
    u = [float(np.max(np.abs(res.surface_velocity), initial=0.0))]
    u += [float(np.max(np.abs(p.u), initial=0.0)) for p in res.profiles]
    return max(max(u), drive * dt)


def check_result(res, what):
    """No NaN or inf in the series or the saved profiles; h >= 0, e >= 0, d >= 0 and u >= 0
    (to round-off, :data:`ROUNDOFF`)."""
    for name in ("t",) + PHYSICAL:
        x = np.asarray(getattr(res, name), dtype=float)
        assert np.all(np.isfinite(x)), f"{what}: {name} has NaN/inf: {x}"
    for p in res.profiles:
        for name in ("y", "u"):
            x = np.asarray(getattr(p, name), dtype=float)
            assert np.all(np.isfinite(x)), f"{what}: profile {name} at t = {p.t} has NaN/inf"
    U = _velocity_scale(res)
    h = np.asarray(res.h, dtype=float)
    floors = {"h": 0.0, "e": 0.0, "d": 0.0, "surface_velocity": -ROUNDOFF * U,
              "discharge": -ROUNDOFF * U * float(np.max(h, initial=0.0))}
    for name, floor in floors.items():
        x = np.asarray(getattr(res, name), dtype=float)
        assert np.all(x >= floor), f"{what}: {name} < 0: {x.min()} (velocity scale {U:.3g})"
    for p in res.profiles:
        assert np.all(np.asarray(p.y) >= 0.0), f"{what}: profile y at t = {p.t} < 0"
        assert np.all(np.asarray(p.u) >= -ROUNDOFF * U), \
            f"{what}: profile u at t = {p.t} < 0: {np.min(p.u)} (velocity scale {U:.3g})"


def check_outputs(root: Path, what):
    """Every timeseries.csv and summary.json under ``root``: finite, h >= 0, u >= 0."""
    for path in root.rglob("timeseries.csv"):
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        for k, row in enumerate(rows):
            for name, text in row.items():
                if name in PHYSICAL or name == "t":
                    x = float(text)
                    assert math.isfinite(x), f"{what}: {path.name} row {k} {name} = {text}"
                    if name in NONNEGATIVE:
                        assert x >= 0.0, f"{what}: {path.name} row {k} {name} = {text} < 0"
    for path in root.rglob("summary.json"):
        def bad(const):
            raise AssertionError(f"{what}: {path} holds {const}")
        json.loads(path.read_text(encoding="utf-8"), parse_constant=bad)


def run_scene_file(raw: bytes, tmp: Path, what="scene file", formulation="moving_grid",
                   solver=None, max_cells=None):
    """Load and simulate a fuzzed scene file through the library: a result that passes
    :func:`check_result`, or a typed error (a failed step's partial result checked too).
    ``max_cells`` caps the scene's cells (for the pairs that take seconds a step at N = 200)."""
    path = tmp / "fuzz.toml"
    path.write_bytes(raw)
    try:
        scene = lcp_basal.load_scene(path)
    except LcpBasalError:
        return "refused"
    try:
        with time_limit(120, what):
            cells = None if max_cells is None else min(scene.run.cells, max_cells)
            res = lcp_basal.simulate(scene, formulation, solver, max_steps=MAX_STEPS,
                                     cells=cells, progress=False)
    except ConvergenceError as exc:
        if exc.partial is not None:
            check_result(exc.partial, what + " (partial)")
        return "failed"
    except LcpBasalError:
        return "refused"
    check_result(res, what)
    return "ran"


def run_cli(argv, tmp: Path, what=None):
    """``lcp_basal.cli.main(argv)`` with ``--out`` in ``tmp``: exit 0 or 2 (argparse's exit
    included), no other exception, outputs checked."""
    out = tmp / "out"
    argv = list(argv) + ["--out", str(out)]
    what = what or " ".join(argv)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), \
                time_limit(120, what):
            rc = cli.main(argv)
    except SystemExit as exc:  # argparse: a malformed flag value
        rc = exc.code
    assert rc in (0, 2), f"{what}: exit status {rc}; stderr: {err.getvalue()[-2000:]}"
    assert "Traceback" not in err.getvalue(), f"{what}: {err.getvalue()[-2000:]}"
    if rc == 2:
        assert len(err.getvalue()) < 4000, f"{what}: a {len(err.getvalue())}-character error"
    check_outputs(tmp, what)
    return rc


FUZZ_SETTINGS = dict(deadline=None, database=None, derandomize=True, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example,
    HealthCheck.function_scoped_fixture])


# ----------------------------------------------------------------------------------------------
# the default-run subset (derandomised; a few seconds each)


@settings(max_examples=60, **FUZZ_SETTINGS)
@given(raw=scene_files())
def test_fuzzed_scene_files_through_the_library(raw, tmp_path_factory):
    run_scene_file(raw, tmp_path_factory.mktemp("scene"))


@settings(max_examples=15, **FUZZ_SETTINGS)
@given(raw=scene_files(), data=st.data())
def test_fuzzed_scene_files_through_the_cli(raw, data, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli-scene")
    path = tmp / "fuzz.toml"
    path.write_bytes(raw)
    run_cli(data.draw(cli_arguments(scene_path=str(path))), tmp)


@settings(max_examples=12, **FUZZ_SETTINGS)
@given(argv=cli_arguments())
def test_fuzzed_cli_arguments(argv, tmp_path_factory):
    run_cli(argv, tmp_path_factory.mktemp("cli"))


def test_the_seeds_run():
    """The unmutated seeds are accepted and run (so the fuzz starts from working scenes)."""
    import tempfile
    for name in SEED_NAMES:
        with tempfile.TemporaryDirectory() as d:
            assert run_scene_file(to_toml(copy.deepcopy(SEEDS[name])).encode(), Path(d),
                                  name) == "ran"


# ----------------------------------------------------------------------------------------------
# what the stress fuzz found in the formulations (left to their owners; strict, so that a fix
# shows)


def test_found_a_brittle_bed_a_hair_above_fragile():
    """Found by the fuzz: first_step_thickness bracketed the Bessel argument up to 2 S' + 10,
    scipy.special.ive is NaN beyond about 1e9, and brentq raised ValueError (S' = 4.6e9 here);
    it now takes the large-S' root 3k/4 + 1/8 = S' beyond S' = 1e6."""
    from lcp_basal import Bed
    scene = lcp_basal.builtin_scene("parez-brittle-start")
    scene = scene.replace(bed=Bed("brittle", tan_phi_e=scene.tan_phi_c + 1e-11))
    res = lcp_basal.simulate(scene, t_end=0.1, dt=0.05, cells=8, progress=False)
    assert res.h[-1] == scene.H  # the jump to the floor, as for a fragile bed


def test_found_moving_grid_linear_reverse_flow():
    """Found by the fuzzer: moving_grid_linear's first step from a steady fragile flow tilted
    steeper (Trento walls, steady at 31.7 deg, then 41.4 deg, dt = 0.005 s, N = 8) ended at
    h = 0.0176 m where moving_grid gives 0.0251 m, with u = -9e-4 m/s near the base (1.5 % of
    the surface velocity), the verdict accepting the step and no ValidityWarning issued. A
    lagged profile that reverses the flow is now reported and the step taken fully implicitly:
    moving_grid's thickness exactly, and no reverse flow."""
    import warnings
    from lcp_basal import Bed, InitialState
    from lcp_basal.errors import ValidityWarning
    scene = lcp_basal.builtin_scene("trento-brittle-start")
    scene = scene.replace(bed=Bed("fragile"), initial=InitialState("steady", theta_deg=31.7))
    kw = dict(t_end=0.005, dt=0.005, cells=8, save_times=[], progress=False)
    with pytest.warns(ValidityWarning, match="the lagged profile reverses the flow"):
        res = lcp_basal.simulate(scene, "moving_grid_linear", **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ValidityWarning)
        ref = lcp_basal.simulate(scene, "moving_grid", **kw)
    assert res.h[-1] == ref.h[-1]
    assert np.min(res.profiles[-1].u) >= -ROUNDOFF * _velocity_scale(res)
