# @package _global_
# Region sensing (model §11, the sensing model of SPATS): an action senses an s x s
# square, one reading y = x . beta + N(0, noise.sigma2) with x = 1/s on its cells; the
# SBL belief is dense. Plain Gaussian noise (noise.model: gaussian; band scales do not
# apply). Policies: nats, rnd, point.
sensing:
  kind: region
  sides: [1, 2, 4, 8]
  shapes: squares   # | rectangles: every h x w box with h, w in sides (SPATS's action
                    #   set, x = 1/sqrt(h w))
noise:
  model: gaussian
sbl:
  gamma0: 1.0e+04   # float32: the dense E-step cancels at larger gamma0, and gamma0 /
                    # noise.sigma2 <= 2e6 (nats_jax/sensing/region.py)
