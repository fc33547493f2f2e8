# @package _global_
# GUTS's mixed team (model §13): two ground robots (Chebyshev radius 3, bands
# sigma2 x [1/5, 1, 4, 9], variance / v^2 by terrain visibility) and one aerial robot
# (the Bresenham line of its flight, variance 8 sigma2, twice as fast). J follows the team.
J: 3                    # J follows the team
team:
  kind: ground_aerial
  agents: [ground, ground, aerial]
  scales: [1.0, 1.0, 1.0]
  speeds: [1.0, 1.0, 2.0]
  aerial_range: null
