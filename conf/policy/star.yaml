# STAR (model §13): NATS with the visibility-risk term, weight reward.risk (1 where it
# is 0); without a terrain every position is equally exposed and STAR is NATS.
name: star
