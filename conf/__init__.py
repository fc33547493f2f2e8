"""Hydra configs of nats_jax (installed as the package `nats_jax.conf`).

Importing it stores the `nats_local` launcher's config, which config.yaml selects."""

import hydra_plugins.nats_jax_launcher.nats_local  # noqa: F401
