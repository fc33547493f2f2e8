"""STAR: NATS with the visibility-risk term (model §13; Bakshi et al., CoRL 2023).

The score is model §4's NATS score minus w_v n(risk(pos_a)), each term normalised over
the candidates by `reward.normalize` (mean, or ptp as the STAR code), risk(p) = q_p +
sum_c v(c, p) q_c with q STAR's threat levels of the SBL posterior (the folded-normal
mean E|beta_c|, `reward.threat_level`; `reward.threat_prior` for a cell never read) and
v the terrain's visibility fraction (`nats.risk_of`). w_v is `reward.risk`, or 1 where
it is 0 (STAR with w_v = 0 is NATS, i.e. GUTS). Everything else is NATS's.
"""

from __future__ import annotations

from nats_jax.policies import nats
from nats_jax.sensing import Sensor
from nats_jax.types import Policy, Spec


def make(spec: Spec, sensor: Sensor) -> Policy:
    return nats.make(spec, sensor, star=True)._replace(label="STAR", color="tab:olive")
