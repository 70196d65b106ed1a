"""Sweep specifications: which fields of a scene and its designs vary, how, and at what level.

A spec is a TOML file::

    name = "compact-baseline"
    scene = "jud2014-compact"        # a scene name, or a path relative to the spec
    level = "metrics"                # metrics | plan | render

    [grid]                           # the Cartesian product of these axes (dotted names, lists of values)
    "rig.baseline_mm" = [70, 90, 110, 130, 150]

    [[variants]]                     # and/or a list of variants, each a table of dotted names
    "design.*.profile.a" = 28.0

    [set]                            # fields set in every variant (a value, or "= expression" of the parameters)
    "rig.position_mm[2]" = "= 120 + rig.baseline_mm / 2"

Dotted names address any field of the scene file (``rig.baseline_mm``, ``world.board.square_mm``,
``rig.cameras[0].focal_mm``; a list of named tables by name, ``rig.parts.standoff-0.p0_mm[2]``, ``*``
matching several) or of a mirror's design (``design.top.profile.a``, ``design.*.body.depth``).  A string
value that starts with ``=`` is an arithmetic expression (``+ - * / **``, parentheses,
``min``/``max``/``sqrt``/``abs``) of the variant's parameters by their dotted names; ``"= none"`` in
``[set]`` leaves a field out (``"rig.mirrors.*.vertex_mm" = "= none"``: the rig is stacked by its baseline).  Errors name the spec file and field.

``[metrics]``, ``[plan]`` and ``[render]`` hold each level's options; ``[report]`` the figures kept in
the table (``figures``) and the Pareto objectives (``pareto = [["pair.overlap_deg", "max"], ...]``);
``[optimise]`` drives Optuna instead of the grid (see :mod:`mirrorlab.sweep.run`).
"""

from __future__ import annotations

import ast
import copy
import fnmatch
import hashlib
import itertools
import json
import math
import operator
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError

__all__ = ["SweepSpec", "OptimiseSpec", "load_spec", "apply_fields", "variant_scene_dict", "variant_hash", "LEVELS",
           "evaluate", "METRICS_DEFAULTS", "code_digest", "scene_inputs_digest", "scene_base_dir"]

LEVELS = ("metrics", "plan", "render")
SPEC_SCHEMA = "mirrorlab.sweep/1"

#: the metrics level's options when a spec gives none
METRICS_DEFAULTS: dict[str, Any] = {"distances_mm": [500.0, 1000.0, 2000.0], "ranges_mm": [250.0, 500.0, 1000.0, 2000.0, 4000.0],
                                    "noise_px": None, "fan": [72, 160], "printability": False}

_LEVEL_DEFAULTS: dict[str, dict[str, Any]] = {
    "metrics": METRICS_DEFAULTS,
    "plan": {"boards": 30, "model": None, "placement": None},
    "render": {"pairs": 4, "test_pairs": 2, "scale": 0.25, "model": "hyperbola:1", "spp": None, "seed": 0,
               "distance_m": None},
}


@dataclass(frozen=True)
class OptimiseSpec:
    """``[optimise]``: ``params`` (``{name: {low, high, log?, step?}}``), ``objectives``
    (``[[figure, "max"|"min"], ...]``), ``trials``, ``sampler`` (``tpe`` | ``nsga2``; default NSGA-II for
    several objectives), ``seed``, ``batch`` (trials asked at once; default the number of workers)."""

    params: Mapping[str, Mapping[str, Any]]
    objectives: tuple[tuple[str, str], ...]
    trials: int = 20
    sampler: str | None = None
    seed: int = 0
    batch: int | None = None

    @property
    def sampler_name(self) -> str:
        return self.sampler or ("nsga2" if len(self.objectives) > 1 else "tpe")


@dataclass(frozen=True)
class SweepSpec:
    name: str
    scene: str
    level: str
    axes: Mapping[str, tuple[Any, ...]]
    variants: tuple[Mapping[str, Any], ...]
    set_fields: Mapping[str, Any]
    options: Mapping[str, Any]
    figures: tuple[str, ...] = ()
    pareto: tuple[tuple[str, str], ...] = ()
    optimise: OptimiseSpec | None = None
    source: str | None = field(default=None, compare=False)
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def params(self) -> tuple[str, ...]:
        names = list(self.axes)
        for v in self.variants:
            names += [k for k in v if k not in names]
        if self.optimise:
            names += [k for k in self.optimise.params if k not in names]
        return tuple(names)

    def points(self) -> list[dict[str, Any]]:
        """Every variant's parameters: the grid's product (in axis order, last fastest), then the list."""
        out: list[dict[str, Any]] = []
        if self.axes:
            names = list(self.axes)
            out += [dict(zip(names, combo)) for combo in itertools.product(*(self.axes[n] for n in names))]
        out += [dict(v) for v in self.variants]
        return out

    def err(self, msg: str, fld: str | None = None) -> InputError:
        return InputError(msg, field=fld, source=self.source)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a sweep spec; errors name the file and the field."""
    p = Path(path)
    try:
        d = tomllib.loads(p.read_text())
    except OSError as e:
        raise InputError(f"cannot read sweep spec: {e.strerror}", source=str(p)) from e
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"invalid TOML: {e}", source=str(p)) from e
    return spec_from_dict(d, source=str(p), base=p.parent)


def spec_from_dict(d: Mapping[str, Any], source: str | None = None, base: Path | None = None) -> SweepSpec:
    E = lambda m, f=None: InputError(m, field=f, source=source)  # noqa: E731
    known = {"schema", "name", "scene", "level", "grid", "variants", "set", "metrics", "plan", "render", "report", "optimise",
             "description"}
    for k in d:
        if k not in known:
            raise E(f"unknown field (known: {', '.join(sorted(known))})", k)
    if d.get("schema", SPEC_SCHEMA) != SPEC_SCHEMA:
        raise E(f"unsupported schema {d.get('schema')!r} (this version reads {SPEC_SCHEMA})", "schema")
    for k in ("name", "scene"):
        if not isinstance(d.get(k), str) or not d[k]:
            raise E("required (a string)", k)
    level = d.get("level", "metrics")
    if level not in LEVELS:
        raise E(f"must be one of {', '.join(LEVELS)}, got {level!r}", "level")
    scene = d["scene"]
    if base is not None and (scene.endswith(".toml") or scene.endswith(".json")) and (base / scene).is_file():
        scene = str(base / scene)
    axes = {}
    for k, v in (d.get("grid") or {}).items():
        if not isinstance(v, list) or not v:
            raise E("a grid axis is a non-empty list of values", f"grid.{k}")
        axes[k] = tuple(v)
    variants = tuple(d.get("variants") or ())
    for i, v in enumerate(variants):
        if not isinstance(v, Mapping):
            raise E("each variant is a table of dotted names", f"variants[{i}]")
    options = {}
    for lv, defaults in _LEVEL_DEFAULTS.items():
        given = dict(d.get(lv) or {})
        for k in given:
            if k not in defaults:
                raise E(f"unknown option (known: {', '.join(defaults)})", f"{lv}.{k}")
        options[lv] = {**defaults, **given}
    rep = d.get("report") or {}
    pareto = tuple((str(a), str(b)) for a, b in (rep.get("pareto") or ()))
    for i, (_, sense) in enumerate(pareto):
        if sense not in ("max", "min"):
            raise E(f"sense must be 'max' or 'min', got {sense!r}", f"report.pareto[{i}]")
    opt = None
    if "optimise" in d:
        o = d["optimise"]
        params = o.get("params") or {}
        if not params:
            raise E("needs [optimise.params.NAME] tables with low and high", "optimise.params")
        for n, pr in params.items():
            if not (isinstance(pr, Mapping) and "low" in pr and "high" in pr and pr["low"] < pr["high"]):
                raise E("needs low < high", f"optimise.params.{n}")
        objs = tuple((str(a), str(b)) for a, b in (o.get("objectives") or ()))
        if not objs:
            raise E("needs at least one [figure, 'max'|'min'] pair", "optimise.objectives")
        for i, (_, sense) in enumerate(objs):
            if sense not in ("max", "min"):
                raise E(f"direction must be 'max' or 'min', got {sense!r}", f"optimise.objectives[{i}]")
        sampler = o.get("sampler")
        if sampler not in (None, "tpe", "nsga2"):
            raise E(f"must be 'tpe' or 'nsga2', got {sampler!r}", "optimise.sampler")
        opt = OptimiseSpec(params, objs, int(o.get("trials", 20)), sampler, int(o.get("seed", 0)),
                           None if o.get("batch") is None else int(o["batch"]))
        if not pareto and len(objs) > 1:
            pareto = objs
    spec = SweepSpec(d["name"], scene, level, axes, variants, dict(d.get("set") or {}), options,
                     tuple(rep.get("figures") or ()), pareto, opt, source, raw=d)
    if not spec.axes and not spec.variants and spec.optimise is None:
        raise E("nothing to sweep: give [grid], [[variants]] or [optimise]", "grid")
    return spec


# -- expressions ------------------------------------------------------------------------------------------

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
        ast.Pow: operator.pow, ast.USub: operator.neg, ast.UAdd: operator.pos}
_FUNCS = {"min": min, "max": max, "sqrt": math.sqrt, "abs": abs}
_NAME = re.compile(r"[A-Za-z_*][\w\-*]*(?:\[\d+\])?(?:\.[A-Za-z_*][\w\-*]*(?:\[\d+\])?)+")


def evaluate(expr: str, params: Mapping[str, Any], where: str = "expression") -> float:
    """An arithmetic expression of the variant's parameters (by dotted name)."""
    names = {}
    text = expr.lstrip("=").strip()
    for i, p in enumerate(sorted(params, key=len, reverse=True)):   # the parameters by name, longest first
        if p in text:
            names[f"_p{i}"] = p
            text = text.replace(p, f"_p{i}")

    def sub(m: re.Match) -> str:
        key = f"_q{len(names)}"
        names[key] = m.group(0)
        return key

    text = _NAME.sub(sub, text)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as e:
        raise InputError(f"not an arithmetic expression: {expr!r} ({e.msg})", field=where) from None

    def ev(n):
        if isinstance(n, ast.Expression):
            return ev(n.body)
        if isinstance(n, ast.Constant) and isinstance(n.value, (int, float)):
            return n.value
        if isinstance(n, ast.BinOp) and type(n.op) in _OPS:
            return _OPS[type(n.op)](ev(n.left), ev(n.right))
        if isinstance(n, ast.UnaryOp) and type(n.op) in _OPS:
            return _OPS[type(n.op)](ev(n.operand))
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in _FUNCS:
            return _FUNCS[n.func.id](*[ev(a) for a in n.args])
        if isinstance(n, ast.Name):
            dotted = names.get(n.id, n.id)
            if dotted not in params:
                raise InputError(f"{expr!r} names {dotted!r}, which is not a parameter of the sweep "
                                 f"(parameters: {', '.join(params) or 'none'})", field=where)
            return float(params[dotted])
        raise InputError(f"not allowed in an expression: {ast.dump(n)[:40]} in {expr!r}", field=where)

    try:
        return float(ev(tree))
    except InputError:
        raise
    except (ArithmeticError, ValueError, TypeError) as e:
        raise InputError(f"{expr!r} cannot be evaluated for {dict(params)}: {e}", field=where) from None


def _is_expression(v: Any, params: Mapping[str, Any]) -> bool:
    return isinstance(v, str) and v.startswith("=")


# -- applying dotted fields ----------------------------------------------------------------------------------

_PART = re.compile(r"^([^\[\]]+)((?:\[\d+\])*)$")


def _split(name: str) -> list[str | int]:
    out: list[str | int] = []
    for piece in name.split("."):
        m = _PART.match(piece)
        if not m:
            raise InputError(f"bad dotted name {name!r}", field=name)
        out.append(m.group(1))
        out += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return out


def _targets(node: Any, key: str | int, name: str) -> list[tuple[Any, str | int]]:
    """Where ``key`` addresses in ``node``: a dict key, a list index, or list items by their ``name``."""
    if isinstance(key, int):
        if not isinstance(node, list) or not -len(node) <= key < len(node):
            raise InputError(f"index [{key}] out of range in {name!r}", field=name)
        return [(node, key)]
    if isinstance(node, dict):
        return [(node, key)]
    if isinstance(node, list):
        hits = [(node, i) for i, it in enumerate(node) if isinstance(it, dict) and fnmatch.fnmatchcase(str(it.get("name")), key)]
        if not hits:
            have = [it.get("name") for it in node if isinstance(it, dict)]
            raise InputError(f"no item named {key!r} in {name!r} (items: {', '.join(map(str, have))})", field=name)
        return hits
    raise InputError(f"{name!r} goes into a value that is not a table", field=name)


def set_dotted(d: Any, name: str, value: Any) -> None:
    """Set ``value`` at the dotted ``name`` in nested dicts/lists ``d`` (in place); ``*`` matches several
    named items; a missing table on the way is made."""
    keys = _split(name)
    nodes = [d]
    for k in keys[:-1]:
        nxt = []
        for n in nodes:
            for parent, kk in _targets(n, k, name):
                if isinstance(parent, dict) and kk not in parent:
                    parent[kk] = {}
                nxt.append(parent[kk])
        nodes = nxt
    for n in nodes:
        for parent, kk in _targets(n, keys[-1], name):
            parent[kk] = copy.deepcopy(value)


def apply_fields(scene_dict: dict[str, Any], designs: dict[str, dict[str, Any]], fields: Mapping[str, Any]) -> None:
    """Apply ``fields`` (dotted name -> value) to a scene dict and its mirrors' design dicts (in place)."""
    for name, value in fields.items():
        if name.startswith("design."):
            rest = name[len("design."):]
            mirror, _, sub = rest.partition(".")
            if not sub:
                raise InputError("a design field is design.MIRROR.FIELD (MIRROR a name or *)", field=name)
            hit = [m for m in designs if fnmatch.fnmatchcase(m, mirror)]
            if not hit:
                raise InputError(f"no mirror {mirror!r} (mirrors: {', '.join(designs)})", field=name)
            for m in hit:
                set_dotted(designs[m], sub, value)
        else:
            set_dotted(scene_dict, name, value)


def scene_base_dir(spec: SweepSpec) -> str | None:
    """The folder the base scene's relative paths resolve against (its file's folder)."""
    from ..scene.scene import load_scene

    src = load_scene(spec.scene).source
    return str(Path(src).parent) if src else None


def variant_scene_dict(spec: SweepSpec, params: Mapping[str, Any]) -> dict[str, Any]:
    """The scene (as a dict, designs inline) of the variant with ``params``: the base scene, its mirrors'
    designs, then the parameters, then ``[set]`` (expressions evaluated against the parameters)."""
    from ..design.presets import load_design
    from ..scene.scene import load_scene

    try:
        sc = load_scene(spec.scene)
    except InputError as e:
        raise spec.err(f"scene {spec.scene!r}: {e}", "scene") from e
    d = sc.to_dict()
    designs = {}
    for m in sc.rig.mirrors:
        design = load_design(sc.design_ref(m.name))
        designs[m.name] = design.to_dict()
        if not design.viewpoint_z_given:   # a derived viewpoint (b + c) follows the swept profile
            designs[m.name].pop("viewpoint_z", None)
        if design.depth_auto:              # and an automatic depth stays automatic
            designs[m.name]["body"]["depth"] = "auto"
            designs[m.name].get("provenance", {}).pop("body.depth", None)
    try:
        apply_fields(d, designs, params)
        resolved = {}
        for k, v in spec.set_fields.items():
            if isinstance(v, str) and v.strip().lower() in ("= none", "=none"):
                resolved[k] = None          # the field left out (e.g. vertex_mm, so the rig stacks by its baseline)
            else:
                resolved[k] = evaluate(v, params, where=f"set.{k}") if _is_expression(v, params) else v
        apply_fields(d, designs, resolved)
    except InputError as e:
        raise InputError(e.message, field=e.field, source=spec.source) from None
    for i, m in enumerate(d["rig"]["mirrors"]):
        m["design"] = designs[m["name"]]
    from ..scene.scene import Scene

    try:                       # refused here, naming the field
        Scene.from_dict(d, source=f"{spec.source or spec.name}: variant {dict(params)}")
    except InputError:
        raise
    except Exception as e:     # noqa: BLE001  (any bad value is the variant's failure, never the sweep's)
        raise InputError(f"variant {dict(params)}: {type(e).__name__}: {e}", source=spec.source) from None
    return d


def scene_inputs_digest(scene_dict: Mapping[str, Any], base_dir: str | None) -> dict[str, str]:
    """SHA-256 of every file a variant's scene reads besides itself (its manufacturing classes' spec files),
    so that editing one reruns the variants that use it."""
    from ..deform.manufacturing import manufacturing_class_path

    out = {}
    refs = {(scene_dict.get("deformation") or {}).get("spec")}
    refs |= {m.get("manufacturing") for m in scene_dict["rig"]["mirrors"]}
    for ref in sorted(r for r in refs if r):
        p = manufacturing_class_path(ref, Path(base_dir) if base_dir else Path.cwd())
        out[ref] = hashlib.sha256(p.read_bytes()).hexdigest()[:16] if p is not None and p.is_file() else "missing"
    return out


_CODE_DIGEST: str | None = None


def code_digest() -> str:
    """SHA-256 of the package's own sources (every ``mirrorlab/**/*.py``), once per process: a result is reused only
    by the code that made it."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        _CODE_DIGEST = h.hexdigest()[:16]
    return _CODE_DIGEST


def variant_hash(level: str, options: Mapping[str, Any], scene_dict: Mapping[str, Any], base_dir: str | None = None) -> str:
    """Content hash of what a variant's result depends on: level, its options, the resolved scene (designs
    inline), the files it reads (:func:`scene_inputs_digest`) and the package's code (:func:`code_digest`)."""
    blob = json.dumps({"level": level, "options": options, "scene": scene_dict, "inputs": scene_inputs_digest(scene_dict, base_dir),
                       "code": code_digest(), "schema": SPEC_SCHEMA}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
