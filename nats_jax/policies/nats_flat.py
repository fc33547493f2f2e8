"""NATS with a noise-unaware belief (model §5): the belief weights every reading with
the band-0 variance, while the world keeps its depth-aware noise. Everything else is
`nats` (`nats.make(..., flat_noise=True)`)."""

from __future__ import annotations

from nats_jax.policies import nats
from nats_jax.sensing import Sensor
from nats_jax.types import Policy, Spec


def make(spec: Spec, sensor: Sensor) -> Policy:
    pol = nats.make(spec, sensor, flat_noise=True)
    # its flat belief is not built for a team's per-agent readings: refused with a team
    return pol._replace(label="NATS (noise-unaware)", color="tab:cyan", teams=False)
