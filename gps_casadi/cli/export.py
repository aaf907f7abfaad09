"""``gps-casadi export-c RUN_DIR --out DIR [--name PREFIX] [--force]``: the trained initializer as C99."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from ..util.files import check_not_inputs, check_output_dir
from .console import out

# What the export writes besides the prefixed files, and what its Makefile builds.
FIXED_FILES = ("example.c", "Makefile", "CMakeLists.txt")
BUILT = ("example",)


def generated_names(prefix: str) -> list[str]:
    """Every file ``export-c --name prefix`` writes or its Makefile builds."""
    own = [f"{prefix}.h", f"{prefix}.c", f"{prefix}_casadi.c", f"{prefix}_casadi.h"]
    built = [f"{prefix}.o", f"{prefix}_casadi.o", f"lib{prefix}.a", f"lib{prefix}.so"]
    return own + built + list(FIXED_FILES) + list(BUILT)


def check_export_name(prefix: str) -> None:
    """A prefix whose files would collide with the fixed ones (``--name example`` wrote its
    initializer into ``example.c`` and then the example program over it) is refused. Compared
    without case: the export may be copied to a case-insensitive file system."""
    fixed = {n.lower() for n in FIXED_FILES + BUILT}
    clash = sorted(
        {
            n
            for n in generated_names(prefix)[:8]
            if n.lower() in fixed or n.lower().rsplit(".", 1)[0] in {f.rsplit(".", 1)[0].lower() for f in fixed}
        }
    )
    if clash:
        raise InputError(
            f"--name {prefix!r}: its files ({', '.join(clash)}) would collide with the export's "
            f"{', '.join(FIXED_FILES + BUILT)}; choose another prefix"
        )


def check_export_out(args: argparse.Namespace) -> Path:
    """``--out`` before the work: writable, not inside the run, and empty unless ``--force``
    (a user's Makefile or example.c in it would be replaced)."""
    dest = check_output_dir(args.out)
    check_not_inputs([dest], [args.run_dir])
    if dest.is_dir() and not args.force:
        present = sorted(p.name for p in dest.iterdir())
        if present:
            mine = [n for n in present if n in generated_names(args.name)]
            raise InputError(
                f"--out {dest}: is not empty ({', '.join(present[:5])}{' ...' if len(present) > 5 else ''}); "
                + (f"the export would replace {', '.join(mine[:5])}; " if mine else "")
                + "choose an empty folder or pass --force"
            )
    return dest


def _cmd_export_c(args: argparse.Namespace) -> int:
    # the export reads the policy through the learning layer (torch): imported only by this verb
    from ..export import export_c

    check_export_name(args.name)
    check_export_out(args)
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
        "--force",
        action="store_true",
        help="write into a folder that is not empty (its files of the same names are replaced)",
    )
    e.add_argument(
        "--general-projection",
        action="store_true",
        dest="general_projection",
        help="use the C interior-point QP even where a closed form was detected",
    )
    e.set_defaults(fn=_cmd_export_c)
