# @package _global_
# A GUTS field team of 4 (model §13): three ground robots and one aerial robot
# (twice as fast); J follows the team.
J: 4                    # J follows the team
team:
  kind: guts4
  agents: [ground, ground, ground, aerial]
  scales: [1.0, 1.0, 1.0, 1.0]
  speeds: [1.0, 1.0, 1.0, 2.0]
  aerial_range: null
