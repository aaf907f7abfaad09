/* example: read initial states x0 on stdin, @P@_NX numbers per line, and print for each a line
 * "status <code>" then, when the code is 0, K lines "x_k (NX numbers) u_k (NU numbers)", %.17g.
 * Build: make (or cmake), run: ./example < states.txt */
#include <stdio.h>
#include "@P@.h"

int main(void) {
  double x0[@P@_NX], X[@P@_K][@P@_NX], U[@P@_K][@P@_NU];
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
    code = @P@_initial_guess(x0, X, U);
    printf("status %d\n", code);
    if (code != @P@_OK) continue;
    for (k = 0; k < @P@_K; ++k) {
      for (i = 0; i < @P@_NX; ++i) printf("%.17g ", X[k][i]);
      for (i = 0; i < @P@_NU; ++i) printf(i + 1 < @P@_NU ? "%.17g " : "%.17g\n", U[k][i]);
    }
  }
}
