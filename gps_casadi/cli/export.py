"""``gps-casadi export-c RUN_DIR --out DIR [--name PREFIX]``: the trained initializer as C99."""

from __future__ import annotations

import argparse
from pathlib import Path

from .console import out


def _cmd_export_c(args: argparse.Namespace) -> int:
    # the export reads the policy through the learning layer (torch): imported only by this verb
    from ..export import export_c

    res = export_c(args.run_dir, args.out, args.name, force_general=args.general_projection, trust_code=args.trust_code)
    p = res.prefix
    out.print(f"wrote {len(res.files)} files to {args.out}: " + ", ".join(f.name for f in res.files), markup=False)
    out.print(f"  projection: {res.projection.description}", markup=False)
    api = f"int {p}_initial_guess_tf(x0, X, U, &t_f)" if res.free_t_f else f"int {p}_initial_guess(x0, X, U)"
    out.print(
        f"  build: make -C {args.out}   run: {args.out}/example < states.txt   (API: {api} in {p}.h)",
        markup=False,
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        "export-c", help="write a run's initializer (network, projection, RK4 rollout) as standalone C99"
    )
    e.add_argument("run_dir", type=Path)
    e.add_argument("--out", type=Path, required=True)
    e.add_argument("--name", default="gps_init", help="C prefix of every exported symbol (default gps_init)")
    e.add_argument(
        "--general-projection",
        action="store_true",
        dest="general_projection",
        help="use the C interior-point QP even where a closed form was detected",
    )
    e.set_defaults(fn=_cmd_export_c)
