"""The sequential convex programming core (torch-free): Clarabel settings, the subproblem's
layout and values, PTR, the interpolating initializers, and batches over many initial states."""
