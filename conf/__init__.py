"""Hydra configs of nats_jax (installed as the package `nats_jax.conf`)."""
