"""Learning: the policy network, LQR samples, the input projection, deployment (rollouts) and
guided policy search. The only layer that imports torch."""
