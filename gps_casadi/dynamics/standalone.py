"""Standalone C of the discretizer: sources, header, Makefile and an example ``demo`` program.

``write_standalone`` writes one interval's map ``(t0, x, u) -> (x_next, A, B)`` as plain C that
builds with only a C compiler and libm (``gps-casadi codegen``). The function comes from
:func:`gps_casadi.dynamics.discretize.standalone_function`, the same chained-substep kernel as the
cached library.
"""

from __future__ import annotations

import os
from pathlib import Path

import casadi as ca

_DEMO = r"""/* demo: read one line of NX + NU numbers (x then u) on stdin and print, one number per
 * token, x_next, then A = dF/dx (row-major), then B = dF/du (row-major), for one RK4-ZOH
 * interval starting at t = 0. Needs only a C compiler and libm. */
#include <stdio.h>
#include <stdlib.h>
#include "{name}.h"

#define NX {nx}
#define NU {nu}

int main(void) {{
  double in[NX + NU];
  for (int i = 0; i < NX + NU; ++i) {{
    if (scanf("%lf", &in[i]) != 1) {{
      fprintf(stderr, "demo: expected %d numbers (x then u) on stdin, got %d\n", NX + NU, i);
      return 2;
    }}
  }}
  double t0 = 0.0, xn[NX], A[NX * NX], B[NX * NU];
  const double *arg[3] = {{&t0, in, in + NX}};
  double *res[3] = {{xn, A, B}};
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  {fn}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int *iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  double *w = malloc(sizeof(double) * (sz_w > 0 ? sz_w : 1));
  const double **argv = malloc(sizeof(double *) * (sz_arg > 3 ? sz_arg : 3));
  double **resv = malloc(sizeof(double *) * (sz_res > 3 ? sz_res : 3));
  for (int i = 0; i < 3; ++i) {{ argv[i] = arg[i]; resv[i] = res[i]; }}
  if ({fn}(argv, resv, iw, w, 0) != 0) {{ fprintf(stderr, "demo: evaluation failed\n"); return 1; }}
  for (int i = 0; i < NX; ++i) printf("%.17g\n", xn[i]);
  /* CasADi stores dense matrices column-major; print row-major. */
  for (int i = 0; i < NX; ++i) for (int j = 0; j < NX; ++j) printf("%.17g\n", A[i + j * NX]);
  for (int i = 0; i < NX; ++i) for (int j = 0; j < NU; ++j) printf("%.17g\n", B[i + j * NX]);
  free(iw); free(w); free(argv); free(resv);
  return 0;
}}
"""

_MAKEFILE = """# Builds the standalone discretizer and its demo with only a C compiler and libm.
CC ?= cc
CFLAGS ?= -O2
demo: demo.c {name}.c {name}.h
\t$(CC) $(CFLAGS) -o demo demo.c {name}.c -lm
lib{name}.a: {name}.c {name}.h
\t$(CC) $(CFLAGS) -c {name}.c -o {name}.o && ar rcs $@ {name}.o
clean:
\trm -f demo *.o *.a
.PHONY: clean
"""


def write_standalone(fn: ca.Function, nx: int, nu: int, out: Path, name: str = "gps_discretizer") -> list[Path]:
    """Write ``fn(t0, x, u) -> (x_next, A, B)`` (dense outputs) as standalone C in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    gen.add(fn)
    gen.generate(str(out) + os.sep)
    (out / "demo.c").write_text(_DEMO.format(name=name, nx=nx, nu=nu, fn=fn.name()))
    (out / "Makefile").write_text(_MAKEFILE.format(name=name))
    return [out / f"{name}.c", out / f"{name}.h", out / "demo.c", out / "Makefile"]
