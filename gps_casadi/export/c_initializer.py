"""``gps-casadi export-c``: a trained run's initial-guess generator as standalone C99.

The export writes, into one directory,

- ``PREFIX.h``/``PREFIX.c``: the network (weights and normalization as ``static const double``
  printed with ``%.17g``, so every value is the exact double), the deployed input projection
  (see :mod:`.projection_tables`), the rollout ``PREFIX_initial_guess`` and thin wrappers of the
  discretizer entry points;
- ``PREFIX_casadi.h``/``PREFIX_casadi.c``: CasADi's C for the RK4-ZOH step (the ``step1`` of
  gps_casadi/dynamics/discretize.py that ``PolicyInitializer`` rolls out through), the interval with its
  Jacobians (``standalone_function``, what ``codegen`` writes) and the non-convex input rows;
- with a free final time (time dilation), the policy's time head t_f = clip(π_t(x_0), min, max)
  as ``static const`` data, and the dilated step and interval instead: they take τ_k = k/(K − 1)
  and t_f (``dilated_step`` and ``standalone_free_time_function``), the interval also returns
  S = ∂F/∂t_f;
- ``example.c``, ``Makefile``, ``CMakeLists.txt``.

CasADi's generated functions take caller-provided work arrays and keep no state; the export
checks that the generated file has no mutable file-scope variable and no heap call, and marks
the parameters it leaves unused so that ``-Wall -Wextra -Werror -pedantic`` holds.

The run is named by the sha256 of its policy and problem files, never by a path: two exports of
one run, from two directories or machines, are byte-identical.
"""

from __future__ import annotations

import ntpath
import os
import posixpath
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from .. import __version__
from ..dynamics.discretize import (
    dilated_model,
    dilated_step,
    rk4_step,
    standalone_free_time_function,
    standalone_function,
)
from ..errors import CompileError, InputError
from ..formats.rundir import RunDir, load_run_problem, read_manifest, sha256_file
from ..learning.network import Policy, load_policy
from ..spec.problem import Problem
from .projection_tables import ProjectionTables, projection_tables

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass
class ExportResult:
    files: list[Path]
    projection: ProjectionTables
    prefix: str
    free_t_f: bool = False  # the export predicts t_f per x0 (PREFIX_FREE_TF 1)


# ---------------------------------------------------------------------------------------------
# the run directory
# ---------------------------------------------------------------------------------------------


def load_run(run_dir: str | Path, trust_code: bool = False) -> tuple[Problem, Policy, dict]:
    """(problem, policy, manifest) of a run directory, the problem from the run's own copies (a
    Python model module in them runs only with ``trust_code``); refuses a policy of other
    dimensions."""
    run = Path(run_dir)
    manifest = read_manifest(run)
    problem = load_run_problem(run, trust_code=trust_code)
    policy, _ = load_policy(RunDir(run).policy)
    m = problem.model
    if policy.nx != m.nx or policy.nu != m.nu:
        raise InputError(
            f"{RunDir(run).policy}: the policy maps {policy.nx} states to {policy.nu} inputs, but the run's "
            f"problem {problem.file} has nx = {m.nx}, nu = {m.nu}"
        )
    check_exportable(problem, policy, RunDir(run).policy)
    return problem, policy, manifest


def check_exportable(problem: Problem, policy: Policy, name: str | Path = "policy.pt") -> None:
    """What the C initializer would get wrong is refused: with a free final time the policy must
    carry a time head of the problem's nx states with finite data. (Python's rollout falls back
    to the problem's t_f guess without a head, i.e. before GPS fitted one; an initializer that
    ignores x0 for t_f is not what a flight computer should be given, so the export says so.)"""
    if problem.free_t_f is None:
        return  # a time head, if any, is unused with a fixed final time (final_times), as in Python
    head = policy.time_head
    if head is None:
        raise InputError(
            f"{name}: horizon.t_f of {problem.file} is free but the policy has no time head (GPS fits "
            "one from its trajectory updates); export-c needs it to predict t_f from x0"
        )
    nx = problem.model.nx
    shapes = (np.shape(head.mean), np.shape(head.std), np.shape(head.coef))
    if shapes != ((nx,), (nx,), (nx + 1,)):
        raise InputError(
            f"{name}: the time head has mean, std, coef of shapes {shapes[0]}, {shapes[1]}, {shapes[2]}; "
            f"the problem's nx = {nx} needs ({nx},), ({nx},), ({nx + 1},)"
        )
    data = np.concatenate([head.mean, head.std, head.coef])
    if not np.all(np.isfinite(data)) or np.any(np.asarray(head.std) == 0):
        raise InputError(f"{name}: the time head holds a non-finite value or a zero std")


def _portable(name: str) -> str:
    """A file's name as the header shows it: the manifest's (relative to where the run was
    started), or its base name where that is absolute. Nothing in an export names a place on
    this machine, so two exports of one run, from anywhere, are byte-identical."""
    if posixpath.isabs(name) or ntpath.isabs(name):
        return ntpath.basename(name) if "\\" in name else posixpath.basename(name)
    return name


def _hash_lines(run: Path, problem: Problem, manifest: dict) -> dict[str, str]:
    """sha256 of policy.pt, of the problem and model files as copied into the run (and of any
    other file the problem read, such as a Python model module), from the manifest; the files by
    name (:func:`_portable`), never by the run directory's path."""
    entries = manifest["sources"]
    root = next(e for e in entries if e["key"] == manifest["root"])
    # the problem was loaded from the run's copies: its model's file name is the copy's path
    model = next(e for e in entries if str(run / e["file"]) == problem.model.file)
    others = [e for e in entries if e is not root and e is not model]
    kind = {".py": "python module", ".csv": "state set"}
    extra = "".join(
        f" *   {kind.get(Path(e['key']).suffix, 'file'):<14s} {_portable(e['name'])}\n"
        f" *                  sha256 {e['sha256']}\n"
        for e in others
    )
    return {
        "policy": sha256_file(RunDir(run).policy),
        "problem": root["sha256"],
        "problem_name": _portable(root["name"]),
        "model": model["sha256"],
        "model_name": _portable(model["name"]),
        "extra": extra,
    }


# ---------------------------------------------------------------------------------------------
# C text helpers
# ---------------------------------------------------------------------------------------------


def c_double(x: float) -> str:
    """The exact double as a C literal (%.17g round-trips every finite double)."""
    if not np.isfinite(x):
        raise CompileError(f"export-c: non-finite constant {x!r} in the exported data")
    s = format(float(x), ".17g")
    return s if any(c in s for c in ".eEn") else s + ".0"


def _c_bound(x: float) -> str:
    """A bound as a C literal: ±HUGE_VAL (math.h's infinity) for ±∞, else the exact double."""
    if np.isinf(x):
        return "HUGE_VAL" if x > 0 else "-HUGE_VAL"
    return c_double(x)


def c_array(ctype: str, name: str, values, shape: tuple[int, ...], infinite: bool = False) -> str:
    """``static const ctype name[d0][d1] = {...};`` (a size-0 dimension becomes 1, zero-filled;
    ``infinite``: ±∞ written as ±HUGE_VAL, elsewhere a non-finite constant is an error)."""
    arr = np.asarray(values, dtype=float if ctype == "double" else np.int64).reshape(shape)
    dims = tuple(max(d, 1) for d in shape)
    full = np.zeros(dims, dtype=arr.dtype)
    full[tuple(slice(0, d) for d in shape)] = arr
    fmt = (_c_bound if infinite else c_double) if ctype == "double" else (lambda v: str(int(v)))

    def rec(a: np.ndarray) -> str:
        if a.ndim == 1:
            return "{" + ", ".join(fmt(v) for v in a) + "}"
        return "{" + ",\n  ".join(rec(b) for b in a) + "}"

    return f"static const {ctype} {name}{''.join(f'[{d}]' for d in dims)} = {rec(full)};\n"


def _template(name: str) -> str:
    return resources.files("gps_casadi.export").joinpath("templates", name).read_text()


def _fill(text: str, prefix: str, **values: str) -> str:
    text = text.replace("@PU@", prefix.upper()).replace("@P@", prefix)
    for k, v in values.items():
        text = text.replace(f"@{k}@", v)
    left = re.findall(r"@[A-Z_]+@", text)
    if left:
        raise CompileError(f"export-c: unfilled template fields {sorted(set(left))}")
    return text


# ---------------------------------------------------------------------------------------------
# the parts
# ---------------------------------------------------------------------------------------------

_FUNC_DEF = re.compile(r"^(?:CASADI_SYMBOL_EXPORT\s+)?(?:static\s+)?[A-Za-z_][\w\s\*]*?\b(\w+)\(([^)]*)\)\s*\{\s*$")


def _mark_unused_parameters(source: str) -> str:
    """Add ``(void)p;`` for every parameter of every function definition (CasADi leaves some unused)."""
    out = []
    for line in source.splitlines():
        out.append(line)
        m = _FUNC_DEF.match(line)
        if m and m.group(2).strip() not in ("", "void"):
            names = [re.findall(r"\w+", p)[-1] for p in m.group(2).split(",")]
            out.append("  " + " ".join(f"(void){n};" for n in names))
    return "\n".join(out) + "\n"


def check_stateless(source: str, name: str) -> None:
    """Refuse generated C with a mutable file-scope variable or a heap call."""
    for i, line in enumerate(source.splitlines(), 1):
        if re.search(r"\b(malloc|calloc|realloc|free)\s*\(", line):
            raise CompileError(f"{name}:{i}: heap call in CasADi's generated code: {line.strip()}")
        if (
            re.match(
                r"^(static\s+)?(?!const\b)(?!static\b)[A-Za-z_][\w\s\*]*\b\w+(\[[^\]]*\])*\s*(=[^=].*)?;\s*$", line
            )
            and "(" not in line
            and not line.startswith(("typedef", "extern", "#", "struct"))
        ):
            raise CompileError(f"{name}:{i}: mutable file-scope variable in CasADi's generated code: {line.strip()}")


def _casadi_functions(problem, prefix: str, tables: ProjectionTables) -> list[ca.Function]:
    """The step (as PolicyInitializer's), the interval with A, B (as codegen's), the non-convex rows.

    With a free final time the step is the dilated ``step1`` of ``_build_free_time`` (the same
    ``dilated_step`` kernel, sliced to x) and the interval adds S = ∂F/∂t_f; both take (τ0, x, u, t_f).
    """
    m = problem.model
    if problem.free_t_f is not None:
        aug = dilated_step(dilated_model(m), 1.0 / (problem.K - 1), problem.substeps)
        t0, x, u, sig = ca.MX.sym("tau0"), ca.MX.sym("x", m.nx), ca.MX.sym("u", m.nu), ca.MX.sym("t_f")
        step = ca.Function(
            f"{prefix}_step_cs",
            [t0, x, u, sig],
            [aug(t0, ca.vertcat(x, sig), u)[: m.nx]],
            ["tau0", "x", "u", "t_f"],
            ["x_next"],
        )
        disc = standalone_free_time_function(m, problem.K, problem.substeps)
        ins, outs = ["tau0", "x", "u", "t_f"], ["x_next", "A", "B", "S"]
    else:
        dt = problem.t_f / (problem.K - 1)
        step = ca.Function(
            f"{prefix}_step_cs",
            [m.t, m.x, m.u],
            [rk4_step(m.f_function(), m.t, m.x, m.u, dt, problem.substeps)],
            ["t0", "x", "u"],
            ["x_next"],
            {"cse": True},
        )
        disc = standalone_function(m, problem.t_f, problem.K, problem.substeps)
        ins, outs = ["t0", "x", "u"], ["x_next", "A", "B"]
    syms = [ca.MX.sym(n, disc.size1_in(i)) for i, n in enumerate(ins)]
    disc = ca.Function(f"{prefix}_discretize_cs", syms, disc.call(syms), ins, outs)
    fns = [step, disc]
    if tables.nonconvex is not None and tables.mode != 0:
        nc = tables.nonconvex
        us = ca.SX.sym("u", nc.size1_in(0))
        fns.append(ca.Function(f"{prefix}_nonconvex_cs", [us], nc.call([us]), ["u"], ["s", "J"], {"cse": True}))
    return fns


def _write_casadi(fns: list[ca.Function], out: Path, prefix: str) -> tuple[Path, Path]:
    name = f"{prefix}_casadi"
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    for f in fns:
        gen.add(f)
    gen.generate(str(out) + os.sep)
    src = out / f"{name}.c"
    text = _mark_unused_parameters(src.read_text())
    check_stateless(text, src.name)
    src.write_text(text)
    return src, out / f"{name}.h"


def _work_defines(fns: list[ca.Function], prefix: str) -> str:
    tags = {"step_cs": "STEP", "discretize_cs": "DISC", "nonconvex_cs": "NC"}
    lines = []
    for f in fns:
        tag = tags[f.name()[len(prefix) + 1 :]]
        for what, val in (("ARG", f.sz_arg()), ("RES", f.sz_res()), ("IW", f.sz_iw()), ("W", f.sz_w())):
            lines.append(f"#define {prefix}_{tag}_SZ_{what} {int(val)}")
    return "\n".join(lines)


def nonzero_columns(W: np.ndarray) -> np.ndarray:
    """(n_out, 2) int: per row of W the first and one past the last nonzero column ([0, 0] for a
    zero row). The C layer sums only over that range: the same sum, since the terms left out are
    exact zeros (W_ij · a_j with a finite), and an ensemble's block-diagonal layers cost their
    members' multiply-adds instead of n² times them."""
    nz = W != 0
    first = np.where(nz.any(axis=1), nz.argmax(axis=1), 0)
    last = np.where(nz.any(axis=1), W.shape[1] - nz[:, ::-1].argmax(axis=1), 0)
    return np.stack([first, last], axis=1).astype(int)


def _network_parts(policy: Policy, prefix: str) -> tuple[str, str, int]:
    """(data, layer calls, width) of u = σ_u · MLP((x − μ_x) / σ_x) + μ_u."""
    sd = policy.normalization()
    data = [c_array("double", f"{prefix}_{n}", sd[n], sd[n].shape) for n in ("x_mean", "x_std", "u_mean", "u_std")]
    linears = policy.layers()
    act = {"relu": 1, "tanh": 2}[policy.activation]
    calls, bufs = [], ("a", "b")
    width = max([policy.nx, policy.nu] + list(policy.hidden))
    for i, (W, b) in enumerate(linears):
        data.append(c_array("double", f"{prefix}_W{i}", W, W.shape))
        data.append(c_array("double", f"{prefix}_b{i}", b, b.shape))
        src, dst = bufs[i % 2], bufs[(i + 1) % 2]
        a = act if i < len(linears) - 1 else 0
        cols = nonzero_columns(W)
        if np.all(cols == [0, W.shape[1]]):  # dense: the plain loop (measured 12 % faster than ranges)
            calls.append(
                f"  {prefix}_layer({W.shape[0]}, {W.shape[1]}, &{prefix}_W{i}[0][0], {prefix}_b{i}, {src}, {dst}, {a});"
            )
            continue
        data.append(c_array("int", f"{prefix}_c{i}", cols, (W.shape[0], 2)))
        calls.append(
            f"  {prefix}_layer_ranges({W.shape[0]}, {W.shape[1]}, &{prefix}_W{i}[0][0], {prefix}_b{i}, "
            f"&{prefix}_c{i}[0][0], {src}, {dst}, {a});"
        )
    # each layer function only where a layer calls it (-Wunused-function under -Werror)
    ranges = ["_layer_ranges(" in c for c in calls]
    data.append(
        f"#define {prefix}_LAYER_DENSE {int(not all(ranges))}\n#define {prefix}_LAYER_RANGES {int(any(ranges))}\n"
    )
    if len(linears) % 2 == 1:  # the output is in b: the template reads a
        calls.append(f"  for (j = 0; j < {policy.nu}; ++j) a[j] = b[j];")
    return "".join(data), "\n".join(calls), width


def _projection_data(t: ProjectionTables, prefix: str, nu: int, K: int) -> str:
    P = prefix
    n_con = len(t.names)
    if t.mode == 0:  # no table is read: emitting them would leave unused statics
        return "".join(f"#define {P}_{n} 0\n" for n in ("N_CON", "N_LIN", "N_SOC", "SOC_ROWS", "N_NC", "NC_ROWS"))
    defs = [
        f"#define {P}_N_CON {n_con}",
        f"#define {P}_N_LIN {len(t.lin_g)}",
        f"#define {P}_N_SOC {len(t.soc_dim)}",
        f"#define {P}_SOC_ROWS {len(t.soc_g)}",
        f"#define {P}_N_NC {len(t.nc_con)}",
        f"#define {P}_NC_ROWS {sum(t.nc_count)}",
        f"#define {P}_CF_NS {len(t.cf_support) if t.mode == 1 else 0}",
        f"#define {P}_CF_BOX {int(t.mode == 1 and t.has_boxes)}",
    ]
    parts = [
        "\n".join(defs) + "\n",
        f"/* input-only constraints, as in gps_casadi/learning/projection.py: {', '.join(t.names) or 'none'} */\n",
        c_array("unsigned char", f"{P}_con_nodes", t.nodes, (n_con, K)),
        c_array("double", f"{P}_lin_G", t.lin_G, (len(t.lin_g), nu)),
        c_array("double", f"{P}_lin_g", t.lin_g, (len(t.lin_g),)),
        c_array("int", f"{P}_lin_con", t.lin_con, (len(t.lin_con),)),
        c_array("int", f"{P}_soc_dim", t.soc_dim, (len(t.soc_dim),)),
        c_array("int", f"{P}_soc_off", t.soc_off, (len(t.soc_off),)),
        c_array("int", f"{P}_soc_con", t.soc_con, (len(t.soc_con),)),
        c_array("double", f"{P}_soc_G", t.soc_G, (len(t.soc_g), nu)),
        c_array("double", f"{P}_soc_g", t.soc_g, (len(t.soc_g),)),
    ]
    if t.nc_con:  # read only under #if N_NC > 0: without rows they would be unused statics
        parts += [
            c_array("int", f"{P}_nc_con", t.nc_con, (len(t.nc_con),)),
            c_array("int", f"{P}_nc_first", t.nc_first, (len(t.nc_first),)),
            c_array("int", f"{P}_nc_count", t.nc_count, (len(t.nc_count),)),
        ]
    if t.mode == 1:
        parts += _closed_form_data(t, P, nu, K)
    return "".join(parts)


def _closed_form_data(t: ProjectionTables, P: str, nu: int, K: int) -> list[str]:
    """The closed form's tables: per row its role and data on the support S (only with rows on
    S: unused, they would be unused statics), and the box of every node (only with box rows)."""
    n_con, S = len(t.names), list(t.cf_support)
    parts = []
    if S:
        parts += [
            "/* closed form on the components cf_support: role 1 ball (radius), 2 cone (unit axis in those\n"
            " * coordinates, tan of the half-angle), 3 shell (R_min), 4 box (see cf_lo, cf_hi) */\n",
            c_array("int", f"{P}_cf_support", S, (len(S),)),
            c_array("int", f"{P}_cf_role", [r.role for r in t.roles], (n_con,)),
            c_array("double", f"{P}_cf_radius", [r.radius for r in t.roles], (n_con,)),
            c_array(
                "double",
                f"{P}_cf_axis",
                [r.axis[S] if r.axis is not None else np.zeros(len(S)) for r in t.roles],
                (n_con, len(S)),
            ),
            c_array("double", f"{P}_cf_tan", [r.tan for r in t.roles], (n_con,)),
        ]
    if t.has_boxes:
        parts += [
            "/* closed form: the box of node k, lo <= u <= hi, of the box rows active there */\n",
            c_array("double", f"{P}_cf_lo", [f.lo for f in t.forms], (K, nu), infinite=True),
            c_array("double", f"{P}_cf_hi", [f.hi for f in t.forms], (K, nu), infinite=True),
        ]
    return parts


def _horizon_parts(problem: Problem, policy: Policy, prefix: str) -> tuple[str, dict[str, str], dict[str, str]]:
    """(time-head data, fields of the .c, fields of the .h) of a fixed or a free final time."""
    P, K, M = prefix, problem.K, problem.substeps
    free = problem.free_t_f
    if free is None:
        dt = problem.t_f / (K - 1)
        body = {
            "HORIZON_SOURCES": "the RK4-ZOH step and interval of gps_casadi/dynamics/discretize.py "
            "(rk4_step as step1, standalone_function as codegen)",
            "HORIZON_IMPL": _fill(_template("horizon_fixed.c"), P),
            "STEP_CALL": f"{P}_x_next(k * {P}_DT, X[k], U[k], X[k + 1])",
        }
        head = {
            "HORIZON_DOC": f"horizon t_f = {problem.t_f:g} (fixed), K = {K} nodes, dt = t_f / (K - 1), "
            f"{M} RK4 substeps per\n * interval with the input held constant (zero-order hold).",
            "MAP_DOC": "x_{k+1} = F(t_k, x_k, u_k), the RK4 map.",
            "HORIZON_DEFINES": _fill(
                _template("horizon_fixed.h"), P, T_F_EXACT=c_double(problem.t_f), DT_EXACT=c_double(dt)
            ),
            "GUESS_STEP": "X[k+1] = F(k dt, X[k], U[k])",
            "GUESS_TF": f"always {P}_T_F (the final time is fixed)",
            "FINAL_TIME_DOC": f"{P}_T_F (fixed).",
            "STEP_API": _fill(_template("horizon_fixed_api.h"), P),
        }
        return "", body, head
    th = policy.time_head
    if th is None:  # check_exportable refused it
        raise AssertionError("internal: a free final time without a time head reached the export")
    nx = problem.model.nx
    data = (
        "/* the time head (TimeHead of gps_casadi/learning/network.py): t_f = c_0 + sum_i c_{i+1} z_i, "
        "z = (x0 - mean) / std */\n"
        + c_array("double", f"{P}_th_mean", th.mean, (nx,))
        + c_array("double", f"{P}_th_std", th.std, (nx,))
        + c_array("double", f"{P}_th_coef", th.coef, (nx + 1,))
    )
    body = {
        "HORIZON_SOURCES": "the policy's time head, and the time-dilated RK4-ZOH step and interval of "
        "gps_casadi/dynamics/discretize.py (dilated_step as the free-t_f step1, standalone_free_time_function)",
        "HORIZON_IMPL": _fill(_template("horizon_free.c"), P),
        "STEP_CALL": f"{P}_x_next(k * {P}_DTAU, t_f, X[k], U[k], X[k + 1])",
    }
    head = {
        "HORIZON_DOC": f"free final time t_f in [{free.min:g}, {free.max:g}] by time dilation "
        f"(t = t_f tau, tau in [0, 1]),\n * K = {K} nodes tau_k = k / (K - 1), t_k = tau_k t_f, {M} RK4 substeps "
        "per interval with the input\n * held constant (zero-order hold). The final time comes from the "
        "policy's time head,\n * an affine function of x0: t_f = clip(c_0 + sum_i c_{i+1} (x0_i - mean_i) / "
        "std_i, T_F_MIN, T_F_MAX).",
        "MAP_DOC": "x_{k+1} = F(tau_k, x_k, u_k, t_f), the dilated\n * RK4 map, with t_f = final_time(x0) "
        "for the whole rollout.",
        "HORIZON_DEFINES": _fill(
            _template("horizon_free.h"),
            P,
            T_F_MIN=c_double(free.min),
            T_F_MAX=c_double(free.max),
            T_F_GUESS=c_double(free.guess),
            DTAU_EXACT=c_double(1.0 / (K - 1)),
        ),
        "GUESS_STEP": f"X[k+1] = F(k DTAU, X[k], U[k], t_f)\n * with t_f = {P}_final_time(x0)",
        "GUESS_TF": f"{P}_final_time(x0), the t_f that PTR starts from together with X and U",
        "FINAL_TIME_DOC": "the time head, clipped to\n * [T_F_MIN, T_F_MAX] (NaN for a non-finite x0).",
        "STEP_API": _fill(_template("horizon_free_api.h"), P),
    }
    return data, body, head


def _names_block(names: list[str], groups) -> str:
    lines = []
    for g in groups:
        for j, n in enumerate(g.names):
            lines.append(f" *   {g.start + j:3d}  {n:<10s} [{g.unit}]")
    return "\n".join(lines) + "\n"


def export_c(
    run_dir: str | Path,
    out: str | Path,
    prefix: str = "gps_init",
    force_general: bool = False,
    trust_code: bool = False,
) -> ExportResult:
    """Write the standalone C of a run's initializer into ``out`` (see the module docstring)."""
    if not _IDENT.match(prefix):
        raise InputError(f"--name {prefix!r}: must be a C identifier ([A-Za-z_][A-Za-z0-9_]*)")
    run = Path(run_dir)
    problem, policy, manifest = load_run(run, trust_code)
    m, K = problem.model, problem.K
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tables = projection_tables(m, K, problem.gps.network.project_inputs, force_general)
    fns = _casadi_functions(problem, prefix, tables)
    csrc, chdr = _write_casadi(fns, out, prefix)
    net_data, layers, width = _network_parts(policy, prefix)
    proj_data = _projection_data(tables, prefix, m.nu, K)
    th_data, h_body, h_head = _horizon_parts(problem, policy, prefix)
    stack_kb = (
        8 * (max(f.sz_w() for f in fns) + 4 * K * (m.nx + m.nu))
        + 8 * (len(tables.lin_g) + len(tables.soc_g) + sum(tables.nc_count) + 1) ** 2 * 3
    ) // 1024 + 1
    body = _fill(
        _template("initializer.c"),
        prefix,
        STACK_KB=str(stack_kb),
        WORK_DEFINES=_work_defines(fns, prefix) + f"\n#define {prefix}_WIDTH {width}",
        DATA=net_data + proj_data + th_data,
        LAYERS=layers,
        PROJECTION=_fill(_template("projection.c"), prefix),
        **h_body,
    )
    hashes = _hash_lines(run, problem, manifest)
    header = _fill(
        _template("header.h"),
        prefix,
        VERSION=__version__,
        CASADI=ca.__version__,  # type: ignore[attr-defined]  # casadi's stubs omit __version__
        H_POLICY=hashes["policy"],
        PROBLEM=hashes["problem_name"],
        H_PROBLEM=hashes["problem"],
        MODEL=hashes["model_name"],
        H_MODEL=hashes["model"],
        H_EXTRA=hashes["extra"],
        MODEL_NAME=m.name,
        K=str(K),
        NX=str(m.nx),
        NU=str(m.nu),
        STATES=_names_block(m.state_names, m.states),
        INPUTS=_names_block(m.input_names, m.inputs),
        PROJ_DOC=tables.description,
        PROJ_CODE=str(tables.mode),
        **h_head,
    )
    files = {
        f"{prefix}.h": header,
        f"{prefix}.c": body,
        "example.c": _fill(_template("example.c"), prefix),
        "Makefile": _fill(_template("Makefile"), prefix),
        "CMakeLists.txt": _fill(_template("CMakeLists.txt"), prefix),
    }
    for name, text in files.items():
        (out / name).write_text(text)
    return ExportResult([out / n for n in files] + [csrc, chdr], tables, prefix, problem.free_t_f is not None)
