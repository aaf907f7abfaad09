"""Issue 14, property-based: mutated model, problem and state-CSV files end in success or a typed
error (a GpsCasadiError: SpecError, InputError, ...), never another exception, a hang or a
runaway allocation.

Mutations start from the bundled files: on the parsed YAML (a key deleted or renamed; a value
replaced by another type, NaN, infinity, a huge number or list, a bad expression) and on the
bytes (invalid UTF-8, a byte-order mark, truncation, a stray character, an alias bomb). A
hypothesis deadline bounds every case's time. The default suite runs a fast subset (100 cases per
test); ``-m slow`` runs 1,000 per test.
"""

from __future__ import annotations

import copy
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from gps_casadi.errors import GpsCasadiError
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.states import read_states_csv, write_states_csv

REPO = Path(__file__).resolve().parents[1]
MODEL_TEXT = (REPO / "models" / "rocket6dof.yaml").read_text()
PROBLEM_TEXT = (
    (REPO / "problems" / "rocket.yaml").read_text().replace("model: ../models/rocket6dof.yaml", "model: m.yaml")
)
MODEL_DATA = yaml.safe_load(MODEL_TEXT)
PROBLEM_DATA = yaml.safe_load(PROBLEM_TEXT)

FAST = settings(max_examples=100, deadline=10_000, suppress_health_check=list(HealthCheck), derandomize=True)
SLOW = settings(max_examples=1000, deadline=10_000, suppress_health_check=list(HealthCheck), derandomize=True)
MEMORY_BOUND_KB = 2_500_000  # peak resident size of the whole test process, after all cases

BAD_EXPRESSIONS = [
    "1/0",
    "10**400",
    "1e999",
    "exp(1e308) * 0",
    "acos(2)",
    "__import__('os').system('true')",
    "m +",
    "norm_2(T, T)",
    "r[10]",
    "r[0:99]",
    "T @ T",
    "",
    "lambda: 0",
    "[1, 2",
    "x" * 500,
    "9" * 400,
    "q[1:3] @ q",
    "open('/etc/passwd')",
    "m.__class__",
    "(" * 200 + "m" + ")" * 200,
    "m ** m ** m",
    "[m, [m, m]]",
    "inv(diag(r))",
    "dcm(r)",
    "sqrt(-1)",
    "T_max[0]",
    "pi = 3",
    "2**2**2**2**2",
    "-1e308 * 10",
    "m if m else m",
    "m < 1",
    "f'{m}'",
    "r[::-1]",
    "r[1:2:0]",
    "norm_2()",
    "cross(r, m)",
    "T_max / 0.0",
]
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 5e-324, 2**63, 10**6]),
    st.text(max_size=12),
    st.sampled_from(BAD_EXPRESSIONS),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.builds(lambda n: [1.0] * n, st.sampled_from([0, 2, 5, 50, 5000])),
)


def _containers(data: Any, path: tuple = ()) -> list[tuple]:
    """Key paths of every node below the root (each is a candidate for a mutation)."""
    out = []
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        out.append(path + (k,))
        out += _containers(v, path + (k,))
    return out


def _parent(data: Any, path: tuple) -> Any:
    for k in path[:-1]:
        data = data[k]
    return data


@st.composite
def mutated_data(draw: st.DrawFn, base: dict) -> dict:
    """``base`` with 1-3 mutations: a node deleted, renamed or replaced by a hostile value."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _containers(data)
        if not paths:
            break
        op = draw(st.sampled_from(["delete", "replace", "replace", "rename", "expression"]))
        strings = [p for p in paths if isinstance(_parent(data, p)[p[-1]], str)]
        if op == "expression" and strings:  # where the expressions are: a bad one, often
            path = draw(st.sampled_from(strings))
            _parent(data, path)[path[-1]] = draw(st.sampled_from(BAD_EXPRESSIONS))
            continue
        path = draw(st.sampled_from(paths))
        parent, key = _parent(data, path), path[-1]
        if op == "delete":
            del parent[key]
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["rx", "T", "m", "t", "vx", "x", "pi", "unknown", "qw"]))] = parent.pop(key)
        else:
            parent[key] = draw(SCALARS)
    return data


@st.composite
def mutated_bytes(draw: st.DrawFn, text: str) -> bytes:
    """The file's bytes with one byte-level mutation."""
    raw = text.encode()
    pos = draw(st.integers(0, len(raw)))
    op = draw(st.sampled_from(["bad-utf8", "bom", "truncate", "stray", "alias", "nul", "tab-indent"]))
    if op == "bad-utf8":
        return raw[:pos] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xe9t\xe9", b"\xed\xa0\x80"])) + raw[pos:]
    if op == "bom":
        return b"\xef\xbb\xbf" + raw
    if op == "truncate":
        return raw[:pos]
    if op == "stray":
        return raw[:pos] + draw(
            st.sampled_from([b":", b"-", b"[", b"{", b"'", b'"', b"&a", b"*a", b"!!python/object "])
        )
        +raw[pos:]
    if op == "alias":
        bomb = b"".join(b"l%d: &l%d [" % (i + 1, i + 1) + b", ".join([b"*l%d" % i] * 9) + b"]\n" for i in range(8))
        return raw + b"\nl0: &l0 [x]\n" + bomb
    if op == "nul":
        return raw[:pos] + b"\0" + raw[pos:]
    return raw.replace(b"\n  ", b"\n\t", 1)


def _dump(data: Any) -> bytes:
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True).encode()


def _load_outcome(model: bytes, problem: bytes) -> str:
    """Load the pair from a fresh folder: "ok" or the typed error's class name. Any other
    exception propagates and fails the property."""
    with tempfile.TemporaryDirectory() as folder:
        Path(folder, "m.yaml").write_bytes(model)
        Path(folder, "p.yaml").write_bytes(problem)
        try:
            p = load_problem(Path(folder, "p.yaml"))
        except GpsCasadiError as exc:
            assert str(exc).strip(), "a typed error must say something"
            return type(exc).__name__
    assert p.model.nx == len(p.model.state_names) and p.K >= 2
    return "ok"


SPEC_CASES = st.one_of(
    st.tuples(st.just("model-data"), mutated_data(MODEL_DATA).map(_dump), st.just(PROBLEM_TEXT.encode())),
    st.tuples(st.just("problem-data"), st.just(MODEL_TEXT.encode()), mutated_data(PROBLEM_DATA).map(_dump)),
    st.tuples(st.just("model-bytes"), mutated_bytes(MODEL_TEXT), st.just(PROBLEM_TEXT.encode())),
    st.tuples(st.just("problem-bytes"), st.just(MODEL_TEXT.encode()), mutated_bytes(PROBLEM_TEXT)),
)


def _check_spec_case(case: tuple[str, bytes, bytes]) -> None:
    kind, model, problem = case
    event(f"{kind}: {_load_outcome(model, problem)}")  # the mix of outcomes, shown by --hypothesis-show-statistics


@FAST
@given(SPEC_CASES)
def test_mutated_specs_end_in_success_or_a_typed_error(case):
    _check_spec_case(case)


@pytest.mark.slow
@SLOW
@given(SPEC_CASES)
def test_mutated_specs_end_in_success_or_a_typed_error_1000(case):
    _check_spec_case(case)


# -- state-set CSVs -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick():
    return load_problem(REPO / "problems" / "rocket_quick.yaml")


def _valid_csv(problem, euler: bool) -> str:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder, "s.csv")
        write_states_csv(path, problem.model, problem.sets["test"].states, euler=euler)
        return path.read_text()


CELLS = st.sampled_from(
    [
        "nan",
        "inf",
        "-inf",
        "1e309",
        "1e308",
        "abc",
        "",
        " ",
        "0x10",
        "1,2",
        '"',
        "1e-400",
        "\u00a0",
        "١",
        "2.0.0",
        "--1",
        "∞",
    ]
)


@st.composite
def mutated_csv(draw: st.DrawFn, text: str) -> bytes:
    """A valid CSV with a cell, row, column or byte-level mutation."""
    rows = [line.split(",") for line in text.splitlines()]
    op = draw(
        st.sampled_from(
            [
                "cell",
                "drop-column",
                "duplicate-column",
                "extra-column",
                "drop-row",
                "short-row",
                "rename-header",
                "bytes",
                "quaternion",
            ]
        )
    )
    r = draw(st.integers(0, len(rows) - 1))
    c = draw(st.integers(0, len(rows[0]) - 1))
    if op == "cell":
        rows[r][c] = draw(CELLS)
    elif op == "drop-column":
        rows = [row[:c] + row[c + 1 :] for row in rows]
    elif op == "duplicate-column":
        rows = [row + [row[c]] for row in rows]
    elif op == "extra-column":
        rows = [row + [draw(st.sampled_from(["roll_deg", "foo", "0", ""]))] for row in rows]
    elif op == "drop-row":
        rows = rows[:r] + rows[r + 1 :]
    elif op == "short-row":
        rows[r] = rows[r][:c]
    elif op == "rename-header":
        rows[0][c] = draw(st.sampled_from(["Rx", "rx ", "\ufeffm", "qw", "yaw_deg", "", "m"]))
    elif op == "quaternion" and len(rows) > 1:
        rows[1] = [draw(CELLS) if i % 3 == 0 else v for i, v in enumerate(rows[1])]
    if op == "bytes":
        return draw(mutated_bytes(text))
    return "\n".join(",".join(row) for row in rows).encode()


def _check_csv_case(problem, data: st.DataObject) -> None:
    euler = data.draw(st.booleans())
    raw = data.draw(mutated_csv(_valid_csv(problem, euler)))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder, "s.csv")
        path.write_bytes(raw)
        try:
            X = read_states_csv(path, problem.model)
        except GpsCasadiError as exc:
            assert str(exc).startswith(str(path)), f"the error must name the file: {exc}"
            event(f"csv: {type(exc).__name__}")
            return
    event("csv: ok")
    assert X.shape[1] == problem.model.nx and np.all(np.isfinite(X))


@FAST
@given(data=st.data())
def test_mutated_state_csvs_end_in_states_or_a_typed_error(quick, data):
    _check_csv_case(quick, data)


@pytest.mark.slow
@SLOW
@given(data=st.data())
def test_mutated_state_csvs_end_in_states_or_a_typed_error_1000(quick, data):
    _check_csv_case(quick, data)


# -- numeric inputs: no hang -------------------------------------------------------------------------
#
# States, parameters, policy weights and guess-file contents drawn with hostile numbers (NaN, ±inf,
# 1e308, 1e200, 5e-324, 0, ...). Every case must end, within the integrator's bound, in a result
# (finite states) or a typed error: the CSV reader's envelope, the policy loader's finite check, the
# guess file's checks, or the bounded DOP853's IntegrationError. One interval of the closed loop is
# integrated per case (what a rollout repeats K - 1 times, each under the same bound).

HOSTILE = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e200, 1e7, 5e-324, 0.0, -0.0]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 10.0),
)
NUMERIC_FAST = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
NUMERIC_SLOW = settings(max_examples=600, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)


@pytest.fixture(scope="module")
def deployed(quick):
    """A small untrained policy (8 hidden, a thrust-sized output mean) of the quick problem."""
    import torch

    from gps_casadi.learning.network import Policy

    torch.manual_seed(0)
    pol = Policy(quick.model.nx, quick.model.nu, [8])
    pol.u_mean.copy_(torch.tensor([0.0, 0.0, 3.0]))
    return pol


def _one_interval(problem, policy, x0: np.ndarray) -> np.ndarray:
    """x_1 of the deployed closed loop from x0 (the projection off: the raw network's input)."""
    from gps_casadi.dynamics.verify import ivp_step
    from gps_casadi.learning.deploy import control

    u = control(policy, None, 0, x0[None, :])[0]
    return ivp_step(problem, 0, x0, u)


def _numeric_case(quick, deployed, kind: str, data: st.DataObject) -> str:
    """One case of ``kind``: "ok" or the typed error's class name; the time is bounded."""
    from gps_casadi.dynamics.verify import MAX_SECONDS
    from gps_casadi.learning.network import load_policy, save_policy
    from gps_casadi.scp.initial import GuessFile

    x0 = quick.sets["test"].states[data.draw(st.integers(0, 3))].copy()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder, np.errstate(all="ignore"):
        try:
            problem, policy = quick, deployed
            if kind == "state":
                for j in data.draw(st.lists(st.integers(0, quick.model.nx - 1), min_size=1, max_size=3)):
                    x0[j] = data.draw(HOSTILE)
                path = Path(folder, "s.csv")
                write_states_csv(path, quick.model, x0[None, :])
                x0 = read_states_csv(path, quick.model)[0]
            elif kind == "parameter":
                name = data.draw(st.sampled_from(["T_max", "alpha_mdot", "m_dry", "J_B", "g_I", "r_T"]))
                value = data.draw(HOSTILE)
                Path(folder, "m.yaml").write_text(MODEL_TEXT)
                Path(folder, "p.yaml").write_text(
                    PROBLEM_TEXT.replace(
                        "parameters: {}",
                        "parameters: {" + f"{name}: {value!r}".replace("nan", ".nan").replace("inf", ".inf") + "}",
                    )
                )
                problem = load_problem(Path(folder, "p.yaml"))
            elif kind == "weight":
                sd = deployed.state_dict()
                key = data.draw(st.sampled_from(sorted(sd)))
                tensor = sd[key].clone().reshape(-1)
                tensor[data.draw(st.integers(0, tensor.numel() - 1))] = data.draw(HOSTILE)
                sd[key] = tensor.reshape(deployed.state_dict()[key].shape)
                policy = deployed.__class__(quick.model.nx, quick.model.nu, [8])
                policy.load_state_dict(sd)
                save_policy(policy, Path(folder, "policy.pt"))
                policy, _ = load_policy(Path(folder, "policy.pt"), quick.model.nx, quick.model.nu)
            else:  # an npz guess file's contents
                X, U = np.tile(x0, (quick.K, 1)), np.tile([0.0, 0.0, 3.0], (quick.K, 1))
                arr = data.draw(st.sampled_from(["X", "U"]))
                target = X if arr == "X" else U
                target.flat[data.draw(st.integers(0, target.size - 1))] = data.draw(HOSTILE)
                np.savez(Path(folder, "g.npz"), X=X, U=U)
                Xg, Ug = GuessFile(quick, Path(folder, "g.npz")).guess(x0)
                assert np.all(np.isfinite(Xg)) and np.all(np.isfinite(Ug))
                return "ok"
            x1 = _one_interval(problem, policy, x0)
            assert np.all(np.isfinite(x1))
            outcome = "ok"
        except GpsCasadiError as exc:
            assert str(exc).strip(), "a typed error must say something"
            outcome = type(exc).__name__
    took = time.perf_counter() - t0
    assert took < MAX_SECONDS + 3.0, f"{kind}: {took:.1f} s"
    return outcome


@NUMERIC_FAST
@given(kind=st.sampled_from(["state", "parameter", "weight", "npz"]), data=st.data())
def test_hostile_numbers_end_in_a_bounded_time(quick, deployed, kind, data):
    event(f"{kind}: {_numeric_case(quick, deployed, kind, data)}")


@pytest.mark.slow
@NUMERIC_SLOW
@given(kind=st.sampled_from(["state", "parameter", "weight", "npz"]), data=st.data())
def test_hostile_numbers_end_in_a_bounded_time_600(quick, deployed, kind, data):
    event(f"{kind}: {_numeric_case(quick, deployed, kind, data)}")


def test_the_cases_stayed_within_the_memory_bound():
    """Runs after the properties (file order): the process' peak resident size stayed bounded."""
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert peak_kb < MEMORY_BOUND_KB, f"peak RSS {peak_kb / 1e6:.2f} GB"
