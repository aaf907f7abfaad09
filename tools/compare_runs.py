"""Two GPS runs side by side: where their time went, and whether they computed the same bits.

    python tools/compare_runs.py RUN_A RUN_B [--record NAME]

For two finished run directories of one problem (e.g. a committed file and an overlay that
changes only how the work is scheduled, such as ``execution.fit_threads``), per GPS iteration
(log.jsonl): the trajectory updates' and the fit's seconds of each, the fit's ratio A / B, and
whether everything else the iteration logged (training loss, validation metrics, J_sel, sample
counts) is equal to the last bit; then the polish (polish.json: seconds, threads, equal apart from
them) and the deployed networks (policy.pt's tensors, compared exactly). Wall-time entries are
the only ones a change of schedule may move; any other difference is a change of result.

Writes docs/results/<date>/<NAME>.md with the command, commit and environment.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from common import record_if_asked, recording_console
from rich.table import Table

from gps_casadi.learning.network import torch_load

TIMES = ("t_update", "t_train", "t_validate", "seconds", "threads", "thread_changes")  # what a schedule may change


def read_logs(run: Path) -> list[dict]:
    path = run / "log.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path}: no iteration log (a GPS run directory, or an ensemble's members/m<j>)")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def polish_threads(info: dict) -> str:
    """'1 thread(s)', with the steps from which the polish widened (polish.json's thread_changes)."""
    text = f"{info.get('threads', 'unrecorded')} thread(s)"
    changes = ", ".join(f"{n} from step {step}" for step, n in info.get("thread_changes", ()))
    return f"{text} ({changes})" if changes else text


def without_times(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in TIMES}


def same(a: object, b: object) -> bool:
    """Equal to the last bit (NaN equal to NaN, as a logged ΔJ of the first iteration is)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def network_difference(a: Path, b: Path) -> tuple[bool, float]:
    """(every tensor of the two policy.pt's state dicts equal, the largest absolute difference)."""
    sa, sb = torch_load(a)["state_dict"], torch_load(b)["state_dict"]
    if sa.keys() != sb.keys():
        raise SystemExit(f"{a} and {b}: networks of different shapes")
    diffs = [float((sa[k] - sb[k]).abs().max()) if sa[k].shape == sb[k].shape else float("inf") for k in sa]
    return all(torch.equal(sa[k], sb[k]) for k in sa), max(diffs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="run directory A")
    ap.add_argument("b", type=Path, help="run directory B")
    ap.add_argument("--record", help="write docs/results/<date>/NAME.md")
    args = ap.parse_args()
    console = recording_console()
    la, lb = read_logs(args.a), read_logs(args.b)
    table = Table(title=f"GPS iterations: A = {args.a}, B = {args.b}")
    for c in ["iteration", "update A [s]", "update B [s]", "fit A [s]", "fit B [s]", "fit A / B", "all else equal"]:
        table.add_column(c, justify="right")
    for x, y in zip(la, lb, strict=False):
        table.add_row(
            str(x["iteration"]),
            f"{x['t_update']:.1f}",
            f"{y['t_update']:.1f}",
            f"{x['t_train']:.1f}",
            f"{y['t_train']:.1f}",
            f"{x['t_train'] / y['t_train']:.2f}",
            "yes" if same(without_times(x), without_times(y)) else "no",
        )
    n = min(len(la), len(lb))
    ua, ub = sum(x["t_update"] for x in la[:n]), sum(y["t_update"] for y in lb[:n])
    fa, fb = sum(x["t_train"] for x in la[:n]), sum(y["t_train"] for y in lb[:n])
    table.add_row("Σ", f"{ua:.1f}", f"{ub:.1f}", f"{fa:.1f}", f"{fb:.1f}", f"{fa / fb:.2f}", "")
    console.print(table)
    if len(la) != len(lb):
        console.print(f"iterations: A {len(la)}, B {len(lb)}")
    pa, pb = args.a / "polish.json", args.b / "polish.json"
    if pa.is_file() and pb.is_file():
        ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
        console.print(
            f"polish: A {ja['seconds']:.1f} s on {polish_threads(ja)}, B {jb['seconds']:.1f} s on "
            f"{polish_threads(jb)}; all else equal: {'yes' if same(without_times(ja), without_times(jb)) else 'no'}"
        )
    equal, diff = network_difference(args.a / "policy.pt", args.b / "policy.pt")
    console.print(f"policy.pt networks: {'equal to the last bit' if equal else f'differ (max |Δ| {diff:.3g})'}")
    record_if_asked(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
