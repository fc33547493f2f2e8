# NATS-exact: NATS's Thompson sample and expected-error decision from a
# Bernoulli belief with the world's exact likelihood (one-sided clip masses or Gaussian,
# depth-aware bands) and a target fraction learned by EM (Beta(2, 2) prior, mode 1/2; k unknown).
name: nats_exact
