/* example: read initial states x0 on stdin, @P@_NX numbers per line, and print for each a line
 * "status <code>" then, when the code is 0, a line "t_f <final time>" (predicted from x0 when
 * @P@_FREE_TF is 1, the fixed @P@_T_F otherwise) and K lines "x_k (NX numbers) u_k (NU numbers)",
 * all %.17g.
 * Build: make (or cmake), run: ./example < states.txt */
#include <stdio.h>
#include "@P@.h"

int main(void) {
  double x0[@P@_NX], X[@P@_K][@P@_NX], U[@P@_K][@P@_NU], t_f;
  for (;;) {
    int i, k, code;
    for (i = 0; i < @P@_NX; ++i) {
      int got = scanf("%lf", &x0[i]);
      if (got == EOF && i == 0) return 0;
      if (got != 1) {
        fprintf(stderr, "example: expected %d numbers per state, got %d\n", @P@_NX, i);
        return 2;
      }
    }
    code = @P@_initial_guess_tf(x0, X, U, &t_f);
    printf("status %d\n", code);
    if (code != @P@_OK) continue;
    printf("t_f %.17g\n", t_f);
    for (k = 0; k < @P@_K; ++k) {
      for (i = 0; i < @P@_NX; ++i) printf("%.17g ", X[k][i]);
      for (i = 0; i < @P@_NU; ++i) printf(i + 1 < @P@_NU ? "%.17g " : "%.17g\n", U[k][i]);
    }
  }
}
