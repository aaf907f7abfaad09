"""``solve --init FILE``: a trajectory .npz (shared or per state) or a waypoint CSV, validated."""

from __future__ import annotations

import numpy as np
import pytest
from test_costs import write

from gps_casadi.cli.main import main
from gps_casadi.errors import InputError
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.scp.initial import GuessFile
from gps_casadi.spec.problem import load_problem


@pytest.fixture()
def cart(tmp_path):
    return write(tmp_path, "running: sum_sq(a)")


def _solve(cart, out, *extra):
    assert main(["--quiet", "solve", str(cart), "--workers", "1", "--out", str(out), *extra]) == 0
    return load_trajectories(out, load_problem(cart))


def test_npz_per_state_from_a_solution_restarts_converged(cart, tmp_path):
    first = _solve(cart, tmp_path / "a.npz")
    again = _solve(cart, tmp_path / "b.npz", "--init", str(tmp_path / "a.npz"))
    assert again["converged"].all()
    assert (again["iterations"] < first["iterations"]).all() and (again["iterations"] <= 2).all()


def test_npz_shared_guess(cart, tmp_path):
    p = load_problem(cart)
    X = np.linspace(p.sets["train"].states[0], np.zeros(4), p.K)
    np.savez(tmp_path / "g.npz", X=X, U=np.full((p.K, 2), 0.1))
    d = _solve(cart, tmp_path / "c.npz", "--init", str(tmp_path / "g.npz"))
    assert d["converged"].all()


def test_waypoint_csv_interpolated(cart, tmp_path):
    p = load_problem(cart)
    f = tmp_path / "w.csv"
    f.write_text("t,px,py\n0.0,2.0,-1.0\n1.5,1.5,0.5\n3.0,0.0,0.0\n")
    g = GuessFile(p, f)
    X, U = g.guess(p.sets["train"].states[0])
    k = np.argmin(np.abs(p.times - 1.5))
    assert X[k, 0] == pytest.approx(np.interp(p.times[k], [0, 1.5, 3], [2, 1.5, 0]))
    assert X.shape == (p.K, 4) and U.shape == (p.K, 2)
    d = _solve(cart, tmp_path / "d.npz", "--init", str(f))
    assert d["converged"].all()


@pytest.mark.parametrize(
    "content, words",
    [
        ("t,px,pz\n0,1,2\n", ["w.csv:1", "unknown state column 'pz'"]),
        ("time,px\n0,1\n", ["w.csv:1", "first column must be t"]),
        ("t,px\n0,1\n2,1\n1,0\n", ["w.csv:4", "times must increase strictly"]),
        ("t,px\n0,1\n1,x\n", ["w.csv:3", "not a number"]),
        ("t,px\n0,1,2\n", ["w.csv:2", "expected 2 values"]),
    ],
)
def test_bad_waypoints_refused(cart, tmp_path, content, words):
    f = tmp_path / "w.csv"
    f.write_text(content)
    with pytest.raises(InputError) as exc:
        GuessFile(load_problem(cart), f)
    for w in words:
        assert w in str(exc.value), str(exc.value)


def test_bad_npz_refused_with_exit_2(cart, tmp_path, capsys):
    np.savez(tmp_path / "bad.npz", X=np.zeros((3, 4)), U=np.zeros((3, 2)))
    assert (
        main(
            [
                "solve",
                str(cart),
                "--workers",
                "1",
                "--out",
                str(tmp_path / "o.npz"),
                "--init",
                str(tmp_path / "bad.npz"),
            ]
        )
        == 2
    )
    err = capsys.readouterr()
    assert "must have shapes (16, 4) and (16, 2) (one shared guess)" in err.out + err.err
    np.savez(tmp_path / "two.npz", X=np.zeros((2, 16, 4)), U=np.zeros((2, 16, 2)))
    assert (
        main(
            [
                "solve",
                str(cart),
                "--workers",
                "1",
                "--out",
                str(tmp_path / "o.npz"),
                "--init",
                str(tmp_path / "two.npz"),
            ]
        )
        == 2
    )
    err = capsys.readouterr()
    assert "holds 2 guesses" in err.out + err.err
