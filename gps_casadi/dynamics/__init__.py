"""Dynamics: the RK4 zero-order-hold discretizer and its Jacobians, C code generation with a
content-hash cache, standalone C, and the independent ``solve_ivp`` verification and metrics."""
