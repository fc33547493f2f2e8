"""Config group `policy`: one file per policy module in nats_jax/policies/."""
