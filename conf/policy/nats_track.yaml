# NATS-track: nats_exact's Bernoulli belief with the walk's prediction step (model §16):
# before each update and decision the cells' probabilities move through the walk's
# kernel at world.move_rate (a lone target's kernel; the no-collision rule ignored).
name: nats_track
