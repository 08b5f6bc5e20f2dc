"""Scenes: the built-in scenes carry the paper's parameters, TOML and Python agree, and every
malformed or ill-posed scene is refused with a message naming the value, the valid range and the fix.

Reference values are those of Capart (2023): section 5 (Parez et al. 2016 conditions) and
section 6 (Columbia and Trento experiments).
"""

from __future__ import annotations

import copy
import json
import math
import re

import numpy as np
import pytest

from lcp_basal import (Bed, Floor, Grains, InitialState, Protocol, RunSettings, Scene, SceneError,
                       Walls, builtin_scene, builtin_scene_names, get_scene, load_scene,
                       scene_from_dict)

G = 9.81


def tand(deg):
    return math.tan(math.radians(deg))


# ----------------------------------------------------------------------------------------------
# a tiny TOML writer (enough for the scene layout), so the round trip does not trust the library


def _toml_value(v) -> str:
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
        return json.dumps(v)  # JSON basic strings are TOML basic strings
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(data: dict) -> str:
    """Top-level scalars and lists first, then one [table] per dict-valued key."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


def test_toml_writer_itself():
    import tomllib
    data = {"a": 1.5, "s": 'x "y" \u00b0', "grains": {"D": float("nan"), "l": [1.0, 2.0]},
            "p": {"schedule": [{"t": 0.0, "theta_deg": 17.0}]}, "b": {"x": True}}
    back = tomllib.loads(to_toml(data))
    assert math.isnan(back["grains"]["D"])
    back["grains"]["D"] = data["grains"]["D"] = 0.0
    assert back == data


# ----------------------------------------------------------------------------------------------
# built-in scenes


# name -> (grains, bed, walls, floor, theta_deg of the protocol, initial state, initial theta_deg)
PAPER = {
    "parez-fragile-start": (
        dict(tan_phi_c=0.26, chi=1.51, D=0.1), dict(kind="fragile"), None, 9.6, 17.0, "rest", None),
    "parez-brittle-start": (
        dict(tan_phi_c=0.26, chi=1.51, D=0.1), dict(kind="brittle", tan_phi_e=0.28), None, 9.6,
        17.0, "rest", None),
    "parez-stop": (
        dict(tan_phi_c=0.26, chi=1.51, D=0.1), dict(kind="fragile"), None, 9.6, 0.0, "steady",
        17.0),
    "columbia-fragile-start": (
        dict(tan_phi_c=0.352, chi=0.517, D=2.32e-3), dict(kind="fragile"),
        dict(W=0.04, mu_w=0.212), None, 27.4, "rest", None),
    "columbia-decelerating": (
        dict(tan_phi_c=0.352, chi=0.517, D=2.32e-3), dict(kind="fragile"),
        dict(W=0.04, mu_w=0.212), None, 25.8, "steady", 27.4),
    "trento-brittle-start": (
        dict(tan_phi_c=0.55, chi=0.34, D=3.5e-3), dict(kind="brittle", tan_phi_e=0.70),
        dict(W=0.05, mu_w=0.30), None, 41.4, "rest", None),
}


def test_builtin_names_include_the_paper_cases():
    names = builtin_scene_names()
    assert isinstance(names, tuple) and list(names) == sorted(names)
    assert set(PAPER) <= set(names)


@pytest.mark.parametrize("name", builtin_scene_names())
def test_builtin_scene_loads_and_documents_itself(name):
    s = builtin_scene(name)
    assert isinstance(s, Scene)
    assert s.name == name
    assert s.description.strip()
    assert "Capart (2023)" in s.reference
    assert re.search(r"\bsection \d", s.reference) and re.search(r"\bfigures? \d", s.reference)
    assert get_scene(name) == s
    assert get_scene(s) is s


@pytest.mark.parametrize("name", sorted(PAPER))
def test_builtin_scene_has_the_paper_parameters(name):
    grains, bed, walls, H, theta, state, theta0 = PAPER[name]
    s = builtin_scene(name)
    for k, v in grains.items():
        assert getattr(s.grains, k) == pytest.approx(v, rel=1e-12), k
    assert s.bed.kind == bed["kind"]
    assert s.bed.fragile == (bed["kind"] == "fragile")
    if bed["kind"] == "brittle":
        assert s.bed.tan_phi_e == pytest.approx(bed["tan_phi_e"])
        assert s.tan_phi_e == pytest.approx(bed["tan_phi_e"])
    else:
        assert s.bed.tan_phi_e is None
        assert s.tan_phi_e == s.tan_phi_c
    if walls is None:
        assert s.walls is None and s.W is None and s.mu_w == 0.0 and s.wall_coefficient == 0.0
    else:
        assert (s.W, s.mu_w) == pytest.approx((walls["W"], walls["mu_w"]))
        assert s.wall_coefficient == pytest.approx(walls["mu_w"] / walls["W"])
    if H is None:
        assert s.floor is None and s.H is None
    else:
        assert s.H == pytest.approx(H)
    assert s.protocol.breakpoints() == ()
    assert s.protocol.theta_deg(0.0) == pytest.approx(theta)
    assert s.protocol.theta_deg(1e3) == pytest.approx(theta)
    assert s.initial.state == state
    assert s.initial.theta_deg == (None if theta0 is None else pytest.approx(theta0))
    assert s.g == pytest.approx(G)


def test_parez_grain_size_is_a_96th_of_the_depth():
    for name in ("parez-fragile-start", "parez-brittle-start", "parez-stop"):
        s = builtin_scene(name)
        assert s.grains.D == pytest.approx(s.H / 96, rel=1e-12)


# ----------------------------------------------------------------------------------------------
# round trips and the two construction routes


@pytest.mark.parametrize("name", builtin_scene_names())
def test_round_trip_through_toml_file(name, tmp_path):
    s = builtin_scene(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(to_toml(s.to_dict()), encoding="utf-8")
    assert load_scene(path) == s
    assert get_scene(str(path)) == s
    assert scene_from_dict(s.to_dict()) == s


def _rich_scene() -> Scene:
    """A scene using every optional part: walls, floor, peak strength, ramps, a profile, g."""
    return Scene(
        grains=Grains(tan_phi_c=0.55, chi=0.34, D=3.5e-3),
        bed=Bed("brittle", tan_phi_e=0.70, tan_phi_p=1.2),
        walls=Walls(W=0.05, mu_w=0.30),
        floor=Floor(H=0.2),
        protocol=Protocol.steps([(0.0, 41.4), (2.0, 30.0, 0.5), (5.0, 45.0)]),
        initial=InitialState("profile", y=(0.0, 0.01, 0.02), u=(0.3, 0.1, 0.0)),
        g=9.80665,
        run=RunSettings(t_end=6.0, dt=0.002, cells=64, save_times=(1.0, 0.5, 3.0)),
        name="rich", description="every optional part", reference="none",
    )


RICH_TOML = """
name = "rich"
description = "every optional part"
reference = "none"
g = 9.80665

[grains]
tan_phi_c = 0.55
chi = 0.34
D = 3.5e-3

[bed]
kind = "brittle"
tan_phi_e = 0.70
tan_phi_p = 1.2

[walls]
W = 0.05
mu_w = 0.30

[floor]
H = 0.2

[protocol]
schedule = [{t = 0.0, theta_deg = 41.4}, {t = 2.0, theta_deg = 30.0, ramp = 0.5},
            {t = 5, theta_deg = 45}]

[initial]
state = "profile"
y = [0, 0.01, 0.02]
u = [0.3, 0.1, 0]

[run]
t_end = 6.0
dt = 0.002
cells = 64
save_times = [1.0, 0.5, 3.0]
"""


def test_python_construction_equals_toml_construction(tmp_path):
    path = tmp_path / "rich.toml"
    path.write_text(RICH_TOML, encoding="utf-8")
    s = _rich_scene()
    assert load_scene(path) == s
    assert s.run.save_times == (0.5, 1.0, 3.0)  # sorted
    assert s.protocol.schedule == ((0.0, 41.4, 0.0), (2.0, 30.0, 0.5), (5.0, 45.0, 0.0))
    # integers in TOML are accepted as numbers and stored as floats
    assert all(isinstance(x, float) for p in s.protocol.schedule for x in p)
    assert isinstance(s.run.cells, int)
    # and the rich scene round-trips too
    path2 = tmp_path / "rich2.toml"
    path2.write_text(to_toml(s.to_dict()), encoding="utf-8")
    assert load_scene(path2) == s


def test_python_construction_of_a_builtin_equals_its_toml():
    ref = builtin_scene("parez-brittle-start")
    s = Scene(grains=Grains(tan_phi_c=0.26, chi=1.51, D=0.1),
              bed=Bed("brittle", tan_phi_e=0.28), floor=Floor(9.6),
              protocol=Protocol.constant(17.0), initial=InitialState("rest"),
              run=RunSettings(t_end=100.0, dt=0.05, cells=200,
                              save_times=(5.0, 10.0, 20.0, 30.0, 40.0, 80.0)),
              name="parez-brittle-start", description=ref.description, reference=ref.reference)
    assert s == ref
    ref = builtin_scene("columbia-decelerating")
    s = Scene(grains=Grains(0.352, 0.517, 0.00232), bed=Bed("fragile"), walls=Walls(0.04, 0.212),
              protocol=Protocol.constant(25.8), initial=InitialState("steady", theta_deg=27.4),
              run=ref.run, name=ref.name, description=ref.description, reference=ref.reference)
    assert s == ref


def test_default_name_comes_from_the_file(tmp_path):
    data = builtin_scene("trento-brittle-start").to_dict()
    del data["name"]
    path = tmp_path / "my-channel.toml"
    path.write_text(to_toml(data), encoding="utf-8")
    assert load_scene(path).name == "my-channel"
    assert scene_from_dict(data).name == "custom"


# ----------------------------------------------------------------------------------------------
# malformed and ill-posed scenes


BASE = {
    "name": "base", "description": "a valid brittle scene with walls and floor", "reference": "-",
    "g": 9.81,
    "grains": {"tan_phi_c": 0.55, "chi": 0.34, "D": 0.0035},
    "bed": {"kind": "brittle", "tan_phi_e": 0.70, "tan_phi_p": 1.2},
    "walls": {"W": 0.05, "mu_w": 0.30},
    "floor": {"H": 0.2},
    "protocol": {"theta_deg": 41.4},
    "initial": {"state": "rest"},
    "run": {"t_end": 1.0, "dt": 0.01, "cells": 50, "save_times": [0.5]},
}
# h_e(41.4 deg) = 0.0303 m, h_c(41.4 deg) = 0.0553 m for BASE


def _set(**changes):
    """BASE with changes; keys are dotted paths, the value DEL removes the key."""
    def make():
        d = copy.deepcopy(BASE)
        for path, value in changes.items():
            *head, last = path.split("__")
            node = d
            for k in head:
                node = node[k]
            if value is DEL:
                del node[last]
            else:
                node[last] = value
        return d
    return make


DEL = object()
NO_WALLS_FLOOR = dict(walls=DEL, floor=DEL, bed={"kind": "fragile"})
SCHED = lambda *pts: {"schedule": [dict(zip(("t", "theta_deg", "ramp"), p)) for p in pts]}  # noqa

MALFORMED = [
    # unknown keys, one per table
    ("unknown-top-key", _set(colour="red"),
     r"unknown key\(s\) \['colour'\] in \[scene\]; valid keys are \[.*'walls'.*\]"),
    ("unknown-grains-key", _set(grains__d=0.1),
     r"unknown key\(s\) \['d'\] in \[grains\]; valid keys are \['D', 'chi', 'tan_phi_c'\] "
     r"\(check the spelling\)"),
    ("unknown-bed-key", _set(bed__tan_phi_x=0.3), r"\['tan_phi_x'\] in \[bed\]"),
    ("unknown-walls-key", _set(walls__width=0.05), r"\['width'\] in \[walls\].*'W', 'mu_w'"),
    ("unknown-floor-key", _set(floor__depth=1.0), r"\['depth'\] in \[floor\]; valid keys are \['H'\]"),
    ("unknown-protocol-key", _set(protocol__angle=30.0), r"\['angle'\] in \[protocol\]"),
    ("unknown-schedule-key", _set(protocol={"schedule": [{"t": 0.0, "theta_deg": 30.0},
                                                         {"t": 1.0, "theta": 35.0}]}),
     r"\['theta'\] in \[protocol\.schedule\[1\]\]"),
    ("unknown-initial-key", _set(initial__velocity=1.0), r"\['velocity'\] in \[initial\]"),
    ("unknown-run-key", _set(run__steps=10), r"\['steps'\] in \[run\].*'cells', 'dt'"),
    # missing tables and keys
    ("missing-grains", _set(grains=DEL), r"missing key\(s\) \['grains'\] in \[scene\]; add them"),
    ("missing-bed", _set(bed=DEL), r"missing key\(s\) \['bed'\] in \[scene\]"),
    ("missing-protocol", _set(protocol=DEL), r"missing key\(s\) \['protocol'\] in \[scene\]"),
    ("missing-D", _set(grains__D=DEL),
     r"missing key\(s\) \['D'\] in \[grains\]; add them \(required keys: \['tan_phi_c', 'chi', 'D'\]"),
    ("missing-bed-kind", _set(bed__kind=DEL), r"missing key\(s\) \['kind'\] in \[bed\]"),
    ("missing-mu_w", _set(walls__mu_w=DEL), r"missing key\(s\) \['mu_w'\] in \[walls\]"),
    ("missing-H", _set(floor__H=DEL), r"missing key\(s\) \['H'\] in \[floor\]"),
    ("missing-initial-state", _set(initial={"theta_deg": 41.4}),
     r"missing key\(s\) \['state'\] in \[initial\]"),
    ("missing-schedule-theta", _set(protocol={"schedule": [{"t": 0.0}]}),
     r"missing key\(s\) \['theta_deg'\] in \[protocol\.schedule\[0\]\]"),
    ("missing-protocol-content", _set(protocol={}),
     r"\[protocol\] needs exactly one of theta_deg .* or schedule"),
    # wrong types
    ("string-for-number", _set(grains__D="0.0035"),
     r"grains\.D = '0\.0035' has type str; a number is required \(write it without quotes"),
    ("bool-for-number", _set(walls__W=True), r"walls\.W = True has type bool; a number is required"),
    ("list-where-table", _set(grains=[0.55, 0.34, 0.0035]),
     r"\[grains\] must be a table \(a TOML section or a dict\), got list"),
    ("table-where-number", _set(floor__H={"value": 0.2}), r"floor\.H = \{'value': 0\.2\} has type dict"),
    ("name-not-string", _set(name=3), r"name = 3 must be a string"),
    ("kind-unknown", _set(bed__kind="compacted"),
     r"bed\.kind = 'compacted' is not a bed kind; choose 'fragile' .* or 'brittle'"),
    ("schedule-not-list", _set(protocol={"schedule": 30.0}),
     r"protocol\.schedule = 30\.0 must be a list of tables"),
    ("schedule-item-not-table", _set(protocol={"schedule": [[0.0, 30.0]]}),
     r"\[protocol\.schedule\[0\]\] must be a table"),
    ("save-times-not-list", _set(run__save_times=0.5), r"run\.save_times = 0\.5 must be a list"),
    ("y-not-list", _set(initial={"state": "profile", "y": 0.01, "u": [0.0]}),
     r"initial\.y = 0\.01 must be a list of numbers"),
    # non-finite values (TOML nan / inf literals)
    ("nan-D", _set(grains__D=math.nan), r"grains\.D = nan is not finite; give a finite number"),
    ("inf-H", _set(floor__H=math.inf), r"floor\.H = inf is not finite"),
    ("-inf-tan-phi-c", _set(grains__tan_phi_c=-math.inf), r"grains\.tan_phi_c = -inf is not finite"),
    ("nan-theta", _set(protocol__theta_deg=math.nan), r"theta_deg = nan is not finite"),
    ("inf-dt", _set(run__dt=math.inf), r"run\.dt = inf is not finite"),
    # non-positive sizes and constants
    ("D-zero", _set(grains__D=0.0), r"grains\.D = 0\.0 must be > 0; give a positive value in SI"),
    ("D-negative", _set(grains__D=-0.0035), r"grains\.D = -0\.0035 must be > 0"),
    ("chi-zero", _set(grains__chi=0.0), r"grains\.chi = 0\.0 must be > 0"),
    ("W-negative", _set(walls__W=-0.05), r"walls\.W = -0\.05 must be > 0"),
    ("H-zero", _set(floor__H=0), r"floor\.H = 0\.0 must be > 0"),
    ("g-zero", _set(g=0.0), r"g = 0\.0 must be > 0"),
    ("g-negative", _set(g=-9.81), r"g = -9\.81 must be > 0"),
    ("tan-phi-c-negative", _set(grains__tan_phi_c=-0.1), r"grains\.tan_phi_c = -0\.1 must be >= 0"),
    ("mu_w-zero", _set(walls__mu_w=0.0),
     r"walls\.mu_w = 0 makes the walls frictionless.*remove the \[walls\] table"),
    ("mu_w-negative", _set(walls__mu_w=-0.3), r"walls\.mu_w = -0\.3 must be >= 0"),
    # bed kinds and strengths
    ("brittle-without-tan-phi-e", _set(bed__tan_phi_e=DEL),
     r"bed\.kind = 'brittle' needs bed\.tan_phi_e .*add it or use kind = 'fragile'"),
    ("fragile-with-tan-phi-e", _set(bed__kind="fragile"),
     r"bed\.tan_phi_e = 0\.7 given for a fragile bed.*remove it, or set kind = 'brittle'"),
    ("tan-phi-e-below-tan-phi-c", _set(bed__tan_phi_e=0.5),
     r"bed\.tan_phi_e = 0\.5 < grains\.tan_phi_c = 0\.55.*give tan_phi_e >= tan_phi_c"),
    ("brittle-with-tan-phi-e-equal-c", _set(bed__tan_phi_e=0.55),
     r"bed\.tan_phi_e = tan_phi_c = 0\.55 describes a fragile bed; set bed\.kind = 'fragile'"),
    ("tan-phi-p-below-tan-phi-e", _set(bed__tan_phi_p=0.6),
     r"bed\.tan_phi_p = 0\.6 < erosion resistance 0\.7: the peak strength .* at least"),
    ("unstable-deposit", _set(bed__tan_phi_p=0.8),
     r"inclination 41\.4 deg has tan theta = 0\.8816 >= bed\.tan_phi_p = 0\.8: the deposit below "
     r"the flow would fail \(eq\. 5\.21\).*use theta < 38\.660 deg or a stronger bed"),
    ("unstable-deposit-later-in-schedule",
     _set(bed__tan_phi_p=0.95, protocol=SCHED((0.0, 30.0), (1.0, 44.0, 0.5))),
     r"inclination 44\.0 deg .* >= bed\.tan_phi_p = 0\.95: the deposit below the flow would fail"),
    ("unstable-deposit-at-tan-phi-p", _set(bed__tan_phi_p=tand(44.0), protocol__theta_deg=44.0),
     r"inclination 44\.0 deg has tan theta = 0\.9657 >= bed\.tan_phi_p = 0\.9656"),
    # ill-posed: a fragile bed mobilised to infinite depth
    ("fragile-rest-no-walls-no-floor", _set(**NO_WALLS_FLOOR),
     r"ill-posed scene: a fragile bed tilted to 41\.4 deg .* > tan_phi_c = 0\.55\) with "
     r"neither side walls nor a floor would mobilise its whole infinite depth at once \(the "
     r"thickness jumps to min\(h_c/2, H\) = infinity.*add \[walls\] or \[floor\]"),
    ("fragile-rest-tilted-later", _set(**NO_WALLS_FLOOR, protocol=SCHED((0.0, 20.0), (3.0, 35.0))),
     r"ill-posed scene: a fragile bed tilted to 35\.0 deg"),
    # inclination protocol
    ("theta-90", _set(protocol__theta_deg=90.0),
     r"theta_deg = 90\.0 is outside \[0, 90\) deg; the model describes flows down a slope"),
    ("theta-negative", _set(protocol__theta_deg=-5.0), r"theta_deg = -5\.0 is outside \[0, 90\) deg"),
    ("schedule-theta-negative", _set(protocol=SCHED((0.0, 30.0), (1.0, -1.0))),
     r"protocol\.schedule\[1\]\.theta_deg = -1\.0 is outside \[0, 90\)"),
    ("schedule-not-at-zero", _set(protocol=SCHED((1.0, 30.0), (2.0, 35.0))),
     r"protocol\.schedule\[0\]\.t = 1\.0 must be 0: the first point sets the inclination"),
    ("schedule-unsorted", _set(protocol=SCHED((0.0, 30.0), (10.0, 35.0), (5.0, 40.0))),
     r"protocol\.schedule\[2\]\.t = 5\.0 starts before the previous change has finished .*sort "
     r"the points"),
    ("schedule-inside-ramp", _set(protocol=SCHED((0.0, 30.0), (1.0, 35.0, 2.0), (2.0, 30.0))),
     r"schedule\[2\]\.t = 2\.0 starts before .*\(t = 1\.0 \+ ramp 2\.0\)"),
    ("schedule-negative-ramp", _set(protocol=SCHED((0.0, 30.0), (1.0, 35.0, -2.0))),
     r"protocol\.schedule\[1\]\.ramp = -2\.0 must be >= 0"),
    ("schedule-empty", _set(protocol={"schedule": []}), r"protocol\.schedule is empty"),
    ("theta-and-schedule", _set(protocol={"theta_deg": 30.0, "schedule": [{"t": 0.0,
                                                                            "theta_deg": 30.0}]}),
     r"\[protocol\] needs exactly one of theta_deg .* or schedule"),
    # initial state
    ("initial-state-unknown", _set(initial={"state": "moving"}),
     r"initial\.state = 'moving' is not a known initial state; choose 'rest', 'steady'"),
    ("rest-with-theta", _set(initial={"state": "rest", "theta_deg": 41.4}),
     r"initial\.theta_deg is not used by initial\.state = 'rest'; remove it"),
    ("steady-without-theta", _set(initial={"state": "steady"}),
     r"initial\.state = 'steady' needs initial\.theta_deg"),
    ("steady-with-profile", _set(initial={"state": "steady", "theta_deg": 41.4, "y": [0.0, 1.0]}),
     r"initial\.y is not used by initial\.state = 'steady'"),
    ("steady-theta-90", _set(initial={"state": "steady", "theta_deg": 95.0}),
     r"initial\.theta_deg = 95\.0 is outside \[0, 90\) deg"),
    ("steady-h-negative", _set(initial={"state": "steady", "theta_deg": 41.4, "h": -0.01}),
     r"initial\.h = -0\.01 must be > 0"),
    ("steady-thicker-than-h_c", _set(initial={"state": "steady", "theta_deg": 41.4, "h": 0.06}),
     r"initial steady state h = 0\.06 m at 41\.4 deg would need a negative basal shear rate .* "
     r"thicker than h_c and would detrain; give a smaller initial\.h"),
    ("steady-thinner-than-h_e", _set(initial={"state": "steady", "theta_deg": 41.4, "h": 0.02}),
     r"initial steady state h = 0\.02 m .* above the bed's maximum .*: it would erode; give h "
     r"between h_e and h_c"),
    ("steady-fragile-thicker-than-h_c",
     _set(bed={"kind": "fragile"}, initial={"state": "steady", "theta_deg": 41.4, "h": 0.06}),
     r"thicker than h_c and would detrain"),
    ("steady-below-floor", _set(initial={"state": "steady", "theta_deg": 41.4, "h": 0.3}),
     r"initial\.h = 0\.3 m is below the floor H = 0\.2 m; give h <= H"),
    ("steady-no-implied-thickness",
     _set(walls=DEL, floor=DEL, initial={"state": "steady", "theta_deg": 41.4}),
     r"initial\.state = 'steady' at theta_deg = 41\.4 has no thickness implied .*give initial\.h"),
    ("profile-missing-u", _set(initial={"state": "profile", "y": [0.0, 0.01]}),
     r"initial\.state = 'profile' needs both initial\.y .* and initial\.u"),
    ("profile-u-base-not-zero",
     _set(initial={"state": "profile", "y": [0.0, 0.01, 0.02], "u": [0.2, 0.1, 0.05]}),
     r"initial\.u\[-1\] = 0\.05 must be 0 \(no slip at the base y = 0\.02\)"),
    ("profile-u-negative",
     _set(initial={"state": "profile", "y": [0.0, 0.01, 0.02], "u": [0.2, -0.1, 0.0]}),
     r"initial\.u has negative values \(min -0\.1\); the model has no reverse flow: give u >= 0"),
    ("profile-y-not-at-zero",
     _set(initial={"state": "profile", "y": [0.005, 0.01, 0.02], "u": [0.2, 0.1, 0.0]}),
     r"initial\.y must start at 0 \(the free surface\) and increase strictly; got y\[0\] = 0\.005"),
    ("profile-y-decreasing",
     _set(initial={"state": "profile", "y": [0.0, 0.02, 0.01], "u": [0.2, 0.1, 0.0]}),
     r"increase strictly; got y\[0\] = 0\.0 and min step -0\.01"),
    ("profile-sizes-differ",
     _set(initial={"state": "profile", "y": [0.0, 0.01, 0.02], "u": [0.2, 0.0]}),
     r"initial\.y has 3 values and initial\.u 2; give the same number, at least 2"),
    ("profile-string-value",
     _set(initial={"state": "profile", "y": [0.0, "0.01"], "u": [0.2, 0.0]}),
     r"initial\.y\[1\] = '0\.01' has type str"),
    ("profile-below-floor",
     _set(initial={"state": "profile", "y": [0.0, 0.1, 0.3], "u": [0.2, 0.1, 0.0]}),
     r"initial profile reaches y = 0\.3 m below the floor H = 0\.2 m; end it at y <= H"),
    # run settings
    ("cells-too-few", _set(run__cells=3), r"run\.cells = 3 must be an integer >= 4"),
    ("cells-float", _set(run__cells=50.5), r"run\.cells = 50\.5 must be an integer >= 4"),
    ("cells-float-integral", _set(run__cells=50.0), r"run\.cells = 50\.0 must be an integer"),
    ("cells-string", _set(run__cells="50"), r"run\.cells = '50' must be an integer"),
    ("dt-zero", _set(run__dt=0.0), r"run\.dt = 0\.0 must be > 0"),
    ("dt-negative", _set(run__dt=-0.01), r"run\.dt = -0\.01 must be > 0"),
    ("t-end-zero", _set(run__t_end=0), r"run\.t_end = 0\.0 must be > 0"),
    ("save-time-negative", _set(run__save_times=[0.5, -1.0]),
     r"run\.save_times\[1\] = -1\.0 must be >= 0"),
]


def test_base_scene_is_valid():
    s = scene_from_dict(copy.deepcopy(BASE))
    assert s.h_e(0.0) == pytest.approx((tand(41.4) - 0.70) * 0.05 / 0.30)
    assert s.h_c(0.0) < s.floor.H


def test_enough_distinct_malformed_cases():
    ids = [c[0] for c in MALFORMED]
    assert len(ids) == len(set(ids)) >= 30


@pytest.mark.parametrize("make, pattern", [c[1:] for c in MALFORMED],
                         ids=[c[0] for c in MALFORMED])
def test_malformed_scene_file_is_refused(make, pattern, tmp_path):
    path = tmp_path / "case.toml"
    path.write_text(to_toml(make()), encoding="utf-8")
    with pytest.raises(SceneError, match=pattern) as info:
        load_scene(path)
    assert str(info.value).startswith("case.toml: ")  # the file is named


@pytest.mark.parametrize("make, pattern", [c[1:] for c in MALFORMED],
                         ids=[c[0] for c in MALFORMED])
def test_malformed_scene_dict_is_refused(make, pattern):
    with pytest.raises(SceneError, match=pattern):
        scene_from_dict(make())


def test_scene_error_is_a_value_error():
    with pytest.raises(ValueError, match=r"grains\.D = -1\.0 must be > 0"):
        Grains(tan_phi_c=0.3, chi=0.5, D=-1.0)


def test_invalid_toml_syntax(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[grains\ntan_phi_c = 0.3\n", encoding="utf-8")
    with pytest.raises(SceneError, match=re.escape(str(path)) + r" is not valid TOML: "):
        load_scene(path)


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nowhere" / "scene.toml"
    with pytest.raises(SceneError, match=r"cannot read scene file " + re.escape(repr(str(path)))
                       + r".*give the path to a \.toml file or the name of a built-in scene"):
        load_scene(path)
    with pytest.raises(SceneError, match=r"cannot read scene file"):
        get_scene(str(path))


def test_unknown_builtin_lists_the_valid_names():
    names = builtin_scene_names()
    pattern = (r"no built-in scene named 'parez-start'; choose one of "
               + re.escape(str(list(names))) + r" or give the path to a \.toml file")
    with pytest.raises(SceneError, match=pattern):
        builtin_scene("parez-start")
    with pytest.raises(SceneError, match=r"no built-in scene named 'parez-start'"):
        get_scene("parez-start")


def test_get_scene_refuses_other_types():
    with pytest.raises(SceneError, match=r"scene = 42 must be a Scene, a built-in scene name or a "
                                         r"\.toml path"):
        get_scene(42)


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(grains={"tan_phi_c": 0.3, "chi": 0.5, "D": 0.01}), r"Scene\.grains must be a Grains, got dict"),
    (dict(walls=(0.04, 0.2)), r"Scene\.walls must be a Walls or None, got tuple"),
    (dict(floor=9.6), r"Scene\.floor must be a Floor or None, got float"),
    (dict(initial="rest"), r"Scene\.initial must be a InitialState, got str"),
    (dict(g=float("nan")), r"g = nan is not finite"),
], ids=["grains-dict", "walls-tuple", "floor-float", "initial-str", "g-nan"])
def test_python_construction_is_validated(kwargs, pattern):
    parts = dict(grains=Grains(0.26, 1.51, 0.1), bed=Bed("fragile"), floor=Floor(9.6),
                 protocol=Protocol.constant(17.0))
    parts.update(kwargs)
    with pytest.raises(SceneError, match=pattern):
        Scene(**parts)


def test_below_threshold_fragile_bed_without_walls_or_floor_is_fine():
    s = Scene(grains=Grains(0.26, 1.51, 0.1), bed=Bed("fragile"), protocol=Protocol.constant(14.0))
    assert s.walls is None and s.floor is None and s.initial.state == "rest"
    # brittle bottomless beds are well posed too (gradual erosion, h ~ t^(2/3))
    Scene(grains=Grains(0.26, 1.51, 0.1), bed=Bed("brittle", tan_phi_e=0.28),
          protocol=Protocol.constant(17.0))


def test_fragile_profile_start_without_walls_or_floor_is_ill_posed():
    with pytest.raises(SceneError, match=r"ill-posed"):
        Scene(grains=Grains(0.26, 1.51, 0.1), bed=Bed("fragile"), protocol=Protocol.constant(17.0),
              initial=InitialState("profile", y=(0.0, 1.0), u=(1.0, 0.0)))


# ----------------------------------------------------------------------------------------------
# protocol


def test_protocol_constant():
    p = Protocol.constant(17.0)
    assert p.schedule == ((0.0, 17.0, 0.0),)
    for t in (0.0, 1.0, 1e6, -1.0):
        assert p.theta_deg(t) == 17.0
    assert p.theta(3.0) == pytest.approx(math.radians(17.0))
    assert p.breakpoints() == ()
    assert p.theta_deg_range() == (17.0, 17.0)


def test_protocol_steps_and_ramps():
    # 10 deg; ramp to 20 over [5, 7]; step to 15 at 10; ramp to 0 over [12, 15]
    p = Protocol.steps([(0, 10), (5, 20, 2), (10, 15), (12, 0, 3)])
    expected = {0.0: 10, 4.999: 10, 5.0: 10, 6.0: 15, 6.5: 17.5, 7.0: 20, 9.999: 20,
                10.0: 15, 11.0: 15, 12.0: 15, 13.5: 7.5, 14.0: 5, 15.0: 0, 100.0: 0}
    for t, th in expected.items():
        assert p.theta_deg(t) == pytest.approx(th, abs=1e-12), t
        assert p.theta(t) == pytest.approx(math.radians(th), abs=1e-12), t
    assert p.breakpoints() == (5.0, 7.0, 10.0, 12.0, 15.0)
    assert p.theta_deg_range() == (0.0, 20.0)


def test_protocol_step_is_right_continuous():
    p = Protocol.steps([(0.0, 17.0), (60.0, 0.0)])
    assert p.theta_deg(np.nextafter(60.0, 0.0)) == 17.0
    assert p.theta_deg(60.0) == 0.0
    assert p.breakpoints() == (60.0,)
    assert p.theta_deg_range() == (0.0, 17.0)


def test_protocol_first_ramp_is_ignored():
    p = Protocol.steps([(0.0, 10.0, 5.0), (1.0, 20.0)])
    assert p.theta_deg(0.5) == 10.0
    assert p.theta_deg(1.0) == 20.0
    assert p.breakpoints() == (1.0,)


def test_protocol_ramp_midpoint_from_toml():
    s = scene_from_dict({**copy.deepcopy(BASE),
                         "protocol": SCHED((0.0, 30.0), (2.0, 40.0, 4.0), (6.0, 35.0))})
    assert s.protocol.theta_deg(4.0) == pytest.approx(35.0)
    assert s.protocol.theta_deg(6.0) == pytest.approx(35.0)
    assert s.protocol.theta_deg(5.9) == pytest.approx(39.75)
    assert sorted(set(s.protocol.breakpoints())) == [2.0, 6.0]
    assert s.tan_theta(4.0) == pytest.approx(tand(35.0))
    assert s.g_perp(4.0) == pytest.approx(9.81 * math.cos(math.radians(35.0)))


def test_protocol_schedule_default_ramp_is_a_step():
    s = scene_from_dict({**copy.deepcopy(BASE),
                         "protocol": {"schedule": [{"t": 0.0, "theta_deg": 30.0},
                                                   {"t": 2.0, "theta_deg": 40.0}]}})
    assert s.protocol.schedule[1] == (2.0, 40.0, 0.0)
    assert s.protocol.theta_deg(1.999) == 30.0 and s.protocol.theta_deg(2.0) == 40.0


def test_protocol_empty_schedule():
    with pytest.raises(SceneError, match=r"protocol\.schedule is empty; give at least one point"):
        Protocol.steps([])


def test_protocol_point_of_wrong_length():
    with pytest.raises(SceneError, match=r"protocol\.schedule\[0\] = \(0\.0, 10\.0\) must be "
                                         r"\(t, theta_deg, ramp\)"):
        Protocol(((0.0, 10.0),))


# ----------------------------------------------------------------------------------------------
# scene helpers, computed independently here


def test_h_c_h_e_columbia_and_trento():
    s = builtin_scene("columbia-fragile-start")
    hc = (tand(27.4) - 0.352) * 0.04 / 0.212
    assert s.h_c(0.0) == pytest.approx(hc, rel=1e-12)
    assert s.h_e(0.0) == pytest.approx(hc, rel=1e-12)  # fragile: the two loci coincide
    assert 0.03 < hc < 0.033  # about 31 mm, the Columbia steady depth scale
    s = builtin_scene("trento-brittle-start")
    assert s.h_c(0.0) == pytest.approx((tand(41.4) - 0.55) * 0.05 / 0.30, rel=1e-12)
    assert s.h_e(0.0) == pytest.approx((tand(41.4) - 0.70) * 0.05 / 0.30, rel=1e-12)
    assert s.h_e(0.0) < s.h_c(0.0)


def test_h_c_h_e_without_walls_are_infinite():
    for name in ("parez-fragile-start", "parez-brittle-start", "parez-stop"):
        s = builtin_scene(name)
        assert s.h_c(0.0) == math.inf and s.h_e(0.0) == math.inf


def test_h_c_follows_the_protocol():
    s = builtin_scene("columbia-fragile-start").replace(
        protocol=Protocol.steps([(0.0, 27.4), (1.0, 25.8)]))
    assert s.h_c(0.5) == pytest.approx((tand(27.4) - 0.352) * 0.04 / 0.212)
    assert s.h_c(1.5) == pytest.approx((tand(25.8) - 0.352) * 0.04 / 0.212)


def test_gamma_max():
    s = builtin_scene("trento-brittle-start")
    gp = G * math.cos(math.radians(41.4))
    for h in (0.0, 1e-3, 0.03):
        expected = (0.70 - 0.55) / (0.34 * 3.5e-3) * math.sqrt(gp * h)
        assert s.gamma_max(h, 0.0) == pytest.approx(expected, rel=1e-12, abs=1e-300)
    h = np.array([1e-3, 4e-3, 9e-3])
    np.testing.assert_allclose(s.gamma_max(h, 0.0) / s.gamma_max(1e-3, 0.0), [1.0, 2.0, 3.0])
    assert s.gamma_max(0.03, 0.0) == pytest.approx(
        (0.15 / (0.34 * 3.5e-3)) * math.sqrt(gp * 0.03))
    assert builtin_scene("columbia-fragile-start").gamma_max(0.02, 0.0) == 0.0


def test_t_c():
    s = builtin_scene("columbia-fragile-start")
    hc = (tand(27.4) - 0.352) * 0.04 / 0.212
    expected = hc ** 1.5 / (math.sqrt(G * math.cos(math.radians(27.4))) * 0.517 * 2.32e-3)
    assert s.t_c() == pytest.approx(expected, rel=1e-12)
    # figure 3: profiles 120 ms apart, colour scale t/t_c from 0 to 1.5 (t_c = 1.57 s here)
    assert 1.4 < s.run.save_times[-1] / expected <= 1.5
    # without walls the floor depth stands in for h_c
    s = builtin_scene("parez-fragile-start")
    expected = 9.6 ** 1.5 / (math.sqrt(G * math.cos(math.radians(17.0))) * 1.51 * 0.1)
    assert s.t_c() == pytest.approx(expected, rel=1e-12)
    assert s.t_c(5.0) == pytest.approx(expected, rel=1e-12)
    # with walls and a floor shallower than h_c, the floor wins
    s = builtin_scene("trento-brittle-start")
    hc = (tand(41.4) - 0.55) * 0.05 / 0.30
    expected = hc ** 1.5 / (math.sqrt(G * math.cos(math.radians(41.4))) * 0.34 * 3.5e-3)
    assert s.t_c() == pytest.approx(expected, rel=1e-12)
    assert 1.4 < s.run.save_times[-1] / expected <= 1.5
    s = s.replace(floor=Floor(0.04))
    expected = 0.04 ** 1.5 / (math.sqrt(G * math.cos(math.radians(41.4))) * 0.34 * 3.5e-3)
    assert s.t_c() == pytest.approx(expected, rel=1e-12)


def test_t_c_undefined():
    s = builtin_scene("columbia-fragile-start").replace(protocol=Protocol.constant(15.0))
    with pytest.raises(SceneError, match=r"scene 'columbia-fragile-start' has no finite critical "
                                         r"thickness at t = 0\.0 .*t_c \(6\.1\) is undefined"):
        s.t_c()
    s = Scene(grains=Grains(0.26, 1.51, 0.1), bed=Bed("brittle", tan_phi_e=0.28),
              protocol=Protocol.constant(17.0))
    with pytest.raises(SceneError, match=r"no walls and no floor"):
        s.t_c()


def test_steady_initial_thickness():
    assert builtin_scene("parez-stop").steady_initial_thickness() == 9.6  # floor-bound
    s = builtin_scene("columbia-decelerating")
    assert s.steady_initial_thickness() == pytest.approx((tand(27.4) - 0.352) * 0.04 / 0.212,
                                                         rel=1e-12)
    # the decelerating flow starts thicker than its new steady state h_c(25.8 deg)
    assert s.steady_initial_thickness() > s.h_c(0.0)
    # a brittle bed defaults to the entrainment locus, an explicit h wins
    t = builtin_scene("trento-brittle-start")
    t1 = t.replace(initial=InitialState("steady", theta_deg=41.4))
    assert t1.steady_initial_thickness() == pytest.approx((tand(41.4) - 0.70) * 0.05 / 0.30)
    t2 = t.replace(initial=InitialState("steady", theta_deg=41.4, h=0.04))
    assert t2.steady_initial_thickness() == 0.04
    # and a floor shallower than the locus bounds it
    t3 = t1.replace(floor=Floor(0.02))
    assert t3.steady_initial_thickness() == 0.02


def test_replace():
    s = builtin_scene("columbia-fragile-start")
    s2 = s.replace(protocol=Protocol.constant(26.0), name="columbia-26")
    assert s2.protocol.theta_deg(0.0) == 26.0 and s2.name == "columbia-26"
    assert s.protocol.theta_deg(0.0) == 27.4 and s.name == "columbia-fragile-start"
    assert s2 != s and s2.grains == s.grains and s2.walls == s.walls
    assert s.replace() == s
    # replace validates again: dropping the walls of a fragile bed at rest is ill-posed
    with pytest.raises(SceneError, match=r"ill-posed scene.*add \[walls\] or \[floor\]"):
        s.replace(walls=None)
    with pytest.raises(SceneError, match=r"deposit below the flow would fail \(eq\. 5\.21\)"):
        s.replace(bed=Bed("fragile", tan_phi_p=0.5))
    with pytest.raises(TypeError):
        s.replace(colour="red")


def test_scenes_are_frozen():
    s = builtin_scene("parez-stop")
    with pytest.raises(AttributeError):
        s.g = 1.0
    with pytest.raises(AttributeError):
        s.grains.D = 1.0
    assert hash(s.grains) == hash(Grains(0.26, 1.51, 0.1))


# a steady flow over a fragile bed sits exactly on h_c, where the basal shear rate is zero only up
# to rounding; scene.py compares it with a tolerance relative to that rounding error itself.
FRAGILE_STEADY_ANGLES = [round(21.0 + 0.1 * k, 1) for k in range(111)]


def test_fragile_steady_state_at_h_c_is_accepted_at_every_inclination():
    base = builtin_scene("columbia-decelerating")
    refused = []
    for th in FRAGILE_STEADY_ANGLES:
        try:
            s = base.replace(initial=InitialState("steady", theta_deg=th))
        except SceneError as exc:
            refused.append((th, str(exc)))
            continue
        assert s.steady_initial_thickness() == pytest.approx((tand(th) - 0.352) * 0.04 / 0.212)
    assert refused == []
